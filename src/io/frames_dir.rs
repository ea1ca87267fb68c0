//! A folder of recorded frames as a [`FrameSource`]: replaying a capture, or frames saved by hand.
//!
//! The frames are the folder's images (`*.jpg`, `*.jpeg`, `*.png`, any case) in file-name order, so
//! numbered names need leading zeros (`frame_000123.jpg`). Their capture times come from an optional
//! [`TIMESTAMPS_FILE`] beside them, a CSV with the header [`TIMESTAMPS_HEADER`] and one row per
//! image:
//!
//! ```text
//! file,camera,t_capture_ns
//! frame_000000.jpg,0,0
//! frame_000001.jpg,0,33366667
//! ```
//!
//! It may list several cameras; a source yields the frames of [`FramesDirOptions::camera`] only.
//! Every image needs a row, no row may name a missing image or repeat one, and per camera the times
//! must increase with the file name; each problem is an error at its line. Without the file, the
//! frames are those of [`FramesDirOptions::camera`] at the fixed [`FramesDirOptions::rate_hz`] from
//! time 0.
//!
//! The images are the files named `*.jpg`, `*.jpeg`, `*.png`, `*.pgm`, `*.ppm`, `*.pnm`, `*.bmp`,
//! `*.tif` or `*.tiff`, but each is read by its content, whatever its name: a JPEG is passed on as
//! read, as a webcam's MJPEG frames are, its size from the frame header (SOF) marker read by
//! [`jpeg_size_px`], which needs no Huffman tables (MJPEG frames omit them), and it is decoded (a
//! damaged one refused) where the pipeline decodes every frame; any other image is decoded to 8-bit
//! grey by [`crate::vision::image_file`], the one still-image reader (bounded size, damage refused).
//! Each file is read within [`files::MAX_IMAGE_FILE_BYTES`] and the timestamps file within
//! [`files::MAX_TEXT_FILE_BYTES`]. Files are read as they are polled, so a folder of 4K frames need
//! not fit in memory.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::hardware::{CameraId, Frame, FrameSource, PixelFormat, SeamError};
use crate::io::files;
use crate::source::FileError;
use crate::time::Timestamp;
use crate::vision::image_file::{self, ImageFileError, ImageFileFormat};

/// The optional timestamps file in a frames folder.
pub const TIMESTAMPS_FILE: &str = "frames.csv";
/// The header line [`TIMESTAMPS_FILE`] starts with.
pub const TIMESTAMPS_HEADER: &str = "file,camera,t_capture_ns";
/// Frame rate without a timestamps file: the ceiling cameras' rate.
pub const DEFAULT_RATE_HZ: f64 = 30.0;

/// Which frames of a folder to play, and at what rate when it has no timestamps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramesDirOptions {
    pub camera: CameraId,
    /// Frames per second when the folder has no [`TIMESTAMPS_FILE`].
    pub rate_hz: f64,
}

impl Default for FramesDirOptions {
    fn default() -> Self {
        Self {
            camera: CameraId(0),
            rate_hz: DEFAULT_RATE_HZ,
        }
    }
}

/// A problem at one line of [`TIMESTAMPS_FILE`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TimestampsProblem {
    #[error("the file is empty; it must start with the header `{TIMESTAMPS_HEADER}`")]
    Empty,
    #[error("the header must be `{TIMESTAMPS_HEADER}`, found `{found}`")]
    Header { found: String },
    #[error("expected 3 comma-separated fields ({TIMESTAMPS_HEADER}), found {found}")]
    FieldCount { found: usize },
    #[error("camera `{value}` is not a camera index from 0 to 255")]
    BadCamera { value: String },
    #[error("t_capture_ns `{value}` is not a whole number of nanoseconds")]
    BadTime { value: String },
    #[error("no image of that name in the folder")]
    UnknownFile,
    #[error("listed again (first on line {first_line})")]
    Duplicate { first_line: usize },
    #[error(
        "t_capture_ns {t_ns} of camera {camera} is not after {previous_t_ns} of {previous_file} \
         (line {previous_line}): times must increase with the file name"
    )]
    NotIncreasing {
        camera: u8,
        t_ns: i64,
        previous_file: String,
        previous_t_ns: i64,
        previous_line: usize,
    },
}

/// Why a frames folder cannot be played.
#[derive(Debug, thiserror::Error)]
pub enum FramesDirError {
    #[error("cannot read the frames folder {dir}: {source}")]
    ReadDir { dir: String, source: std::io::Error },
    #[error("the frames folder {dir} holds no images (*.{})", IMAGE_EXTENSIONS.join(", *."))]
    NoImages { dir: String },
    #[error(transparent)]
    ReadTimestamps(files::FileError),
    #[error(transparent)]
    Timestamps(#[from] FileError<TimestampsProblem>),
    #[error("{csv} has no row for the image {file}: with a timestamps file every image needs one")]
    Unlisted { csv: String, file: String },
    #[error("{csv} lists no frames of camera {camera} (it lists cameras {present:?})")]
    NoFramesForCamera {
        csv: String,
        camera: u8,
        present: Vec<u8>,
    },
    #[error("rate_hz = {rate_hz}: the frame rate must be positive and finite")]
    BadRate { rate_hz: f64 },
    #[error(transparent)]
    ReadFrame(files::FileError),
    #[error("the frame {path} is not a JPEG with a frame header (SOF marker)")]
    BadJpeg { path: String },
    #[error("cannot decode the frame {path}: {source}")]
    BadImage {
        path: String,
        source: ImageFileError,
    },
}

/// The file names (extensions, any case) a frames folder plays.
const IMAGE_EXTENSIONS: [&str; 9] = [
    "jpg", "jpeg", "png", "pgm", "ppm", "pnm", "bmp", "tif", "tiff",
];

/// Whether `path` is named as an image (its content decides how it is read).
fn is_image_name(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// A frame still to be read.
#[derive(Clone, Debug, PartialEq)]
struct PlannedFrame {
    path: PathBuf,
    t_capture: Timestamp,
}

/// One row of [`TIMESTAMPS_FILE`].
#[derive(Clone, Debug, PartialEq)]
struct TimestampRow {
    line: usize,
    camera: u8,
    t_capture: Timestamp,
}

/// The frames of one camera from a folder, read as they are polled.
#[derive(Debug)]
pub struct FramesDir {
    camera: CameraId,
    frames: Vec<PlannedFrame>,
    next: usize,
}

impl FramesDir {
    /// Lists the images of `dir` and their times (see the module documentation); reads no image.
    pub fn open(dir: impl AsRef<Path>, options: &FramesDirOptions) -> Result<Self, FramesDirError> {
        let dir = dir.as_ref();
        if !(options.rate_hz.is_finite() && options.rate_hz > 0.0) {
            return Err(FramesDirError::BadRate {
                rate_hz: options.rate_hz,
            });
        }
        let images = list_images(dir)?;
        let csv_path = dir.join(TIMESTAMPS_FILE);
        let frames = if csv_path.exists() {
            let text = files::read_text(&csv_path).map_err(FramesDirError::ReadTimestamps)?;
            let csv = csv_path.display().to_string();
            let rows = parse_timestamps(&csv, &text, &images)?;
            frames_from_rows(&csv, &images, &rows, options.camera)?
        } else {
            frames_at_rate(&images, options.rate_hz)
        };
        Ok(Self {
            camera: options.camera,
            frames,
            next: 0,
        })
    }

    /// Frames in the folder for this camera.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether this camera has no frames (never true of an opened folder).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Frames not yet read.
    pub fn remaining(&self) -> usize {
        self.frames.len().saturating_sub(self.next)
    }

    /// Reads the next frame; `None` after the last. A frame that cannot be read is an error naming
    /// its file, and the next call goes on with the frame after it.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, FramesDirError> {
        let sequence = self.next;
        let Some(planned) = self.frames.get(sequence) else {
            return Ok(None);
        };
        self.next += 1;
        let mut frame = read_frame(planned)?;
        frame.camera = self.camera;
        frame.sequence = u64::try_from(sequence).unwrap_or(u64::MAX);
        Ok(Some(frame))
    }
}

impl FrameSource for FramesDir {
    fn camera(&self) -> CameraId {
        self.camera
    }

    fn poll_frame(&mut self) -> Result<Option<Frame>, SeamError> {
        self.next_frame().map_err(|e| SeamError::Device {
            message: e.to_string(),
        })
    }
}

/// The images of `dir` by file name.
fn list_images(dir: &Path) -> Result<BTreeMap<String, PathBuf>, FramesDirError> {
    let read_dir_error = |source| FramesDirError::ReadDir {
        dir: dir.display().to_string(),
        source,
    };
    let mut images = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(read_dir_error)? {
        let path = entry.map_err(read_dir_error)?.path();
        if let (true, Some(name)) = (is_image_name(&path), path.file_name()) {
            let name = name.to_string_lossy().into_owned();
            images.insert(name, path);
        }
    }
    if images.is_empty() {
        return Err(FramesDirError::NoImages {
            dir: dir.display().to_string(),
        });
    }
    Ok(images)
}

/// Every image at `rate_hz` from time 0, in file-name order.
fn frames_at_rate(images: &BTreeMap<String, PathBuf>, rate_hz: f64) -> Vec<PlannedFrame> {
    images
        .values()
        .enumerate()
        .map(|(i, path)| PlannedFrame {
            path: path.clone(),
            // From the index each time, so rounding does not accumulate.
            t_capture: Timestamp::from_secs_f64(i as f64 / rate_hz),
        })
        .collect()
}

/// The rows of the timestamps file `csv` by file name; every named file must be in `images`.
fn parse_timestamps<V>(
    csv: &str,
    text: &str,
    images: &BTreeMap<String, V>,
) -> Result<BTreeMap<String, TimestampRow>, FileError<TimestampsProblem>> {
    let error = |line: usize, element: &str, problem| FileError {
        file: csv.to_owned(),
        line,
        element: element.to_owned(),
        problem,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let Some((header_line, header)) = lines.next() else {
        return Err(error(1, "", TimestampsProblem::Empty));
    };
    let header_fields: Vec<&str> = header.split(',').map(str::trim).collect();
    if header_fields.join(",") != TIMESTAMPS_HEADER {
        let found = header.to_owned();
        return Err(error(header_line, "", TimestampsProblem::Header { found }));
    }
    let mut rows: BTreeMap<String, TimestampRow> = BTreeMap::new();
    for (line, text) in lines {
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        let &[file, camera, t_ns] = fields.as_slice() else {
            let found = fields.len();
            return Err(error(line, "", TimestampsProblem::FieldCount { found }));
        };
        let element = format!("file \"{file}\"");
        let camera = camera.parse::<u8>().map_err(|_| {
            let value = camera.to_owned();
            error(line, &element, TimestampsProblem::BadCamera { value })
        })?;
        let t_ns = t_ns.parse::<i64>().map_err(|_| {
            let value = t_ns.to_owned();
            error(line, &element, TimestampsProblem::BadTime { value })
        })?;
        if !images.contains_key(file) {
            return Err(error(line, &element, TimestampsProblem::UnknownFile));
        }
        if let Some(first) = rows.get(file) {
            let first_line = first.line;
            return Err(error(
                line,
                &element,
                TimestampsProblem::Duplicate { first_line },
            ));
        }
        let row = TimestampRow {
            line,
            camera,
            t_capture: Timestamp::from_ns(t_ns),
        };
        rows.insert(file.to_owned(), row);
    }
    Ok(rows)
}

/// The frames of `camera` from the rows, checked: every image listed, times increasing.
fn frames_from_rows(
    csv: &str,
    images: &BTreeMap<String, PathBuf>,
    rows: &BTreeMap<String, TimestampRow>,
    camera: CameraId,
) -> Result<Vec<PlannedFrame>, FramesDirError> {
    if let Some(file) = images.keys().find(|name| !rows.contains_key(*name)) {
        return Err(FramesDirError::Unlisted {
            csv: csv.to_owned(),
            file: file.clone(),
        });
    }
    check_times_increase(csv, rows)?;
    let frames: Vec<PlannedFrame> = images
        .iter()
        .filter_map(|(name, path)| {
            let row = rows.get(name).filter(|row| row.camera == camera.0)?;
            Some(PlannedFrame {
                path: path.clone(),
                t_capture: row.t_capture,
            })
        })
        .collect();
    if frames.is_empty() {
        let present: BTreeSet<u8> = rows.values().map(|row| row.camera).collect();
        return Err(FramesDirError::NoFramesForCamera {
            csv: csv.to_owned(),
            camera: camera.0,
            present: present.into_iter().collect(),
        });
    }
    Ok(frames)
}

/// Per camera, in file-name order, each time must be after the one before.
fn check_times_increase(
    csv: &str,
    rows: &BTreeMap<String, TimestampRow>,
) -> Result<(), FileError<TimestampsProblem>> {
    let mut previous: BTreeMap<u8, (&str, &TimestampRow)> = BTreeMap::new();
    for (file, row) in rows {
        if let Some(&(previous_file, before)) = previous.get(&row.camera)
            && row.t_capture <= before.t_capture
        {
            return Err(FileError {
                file: csv.to_owned(),
                line: row.line,
                element: format!("file \"{file}\""),
                problem: TimestampsProblem::NotIncreasing {
                    camera: row.camera,
                    t_ns: row.t_capture.t_ns,
                    previous_file: previous_file.to_owned(),
                    previous_t_ns: before.t_capture.t_ns,
                    previous_line: before.line,
                },
            });
        }
        previous.insert(row.camera, (file, row));
    }
    Ok(())
}

/// Reads one planned frame (camera and sequence are the caller's to set).
fn read_frame(planned: &PlannedFrame) -> Result<Frame, FramesDirError> {
    let path = || planned.path.display().to_string();
    let bytes = files::read_bytes(&planned.path, files::MAX_IMAGE_FILE_BYTES)
        .map_err(FramesDirError::ReadFrame)?;
    let is_jpeg = ImageFileFormat::of_bytes(&bytes) == Some(ImageFileFormat::Jpeg);
    let (width_px, height_px, format, data): (u32, u32, PixelFormat, Arc<[u8]>) = match is_jpeg {
        true => {
            let (width_px, height_px) =
                jpeg_size_px(&bytes).ok_or_else(|| FramesDirError::BadJpeg { path: path() })?;
            (width_px, height_px, PixelFormat::Jpeg, bytes.into())
        }
        false => {
            let gray =
                image_file::decode_gray(&bytes).map_err(|source| FramesDirError::BadImage {
                    path: path(),
                    source,
                })?;
            let (width_px, height_px) = gray.dimensions();
            (
                width_px,
                height_px,
                PixelFormat::Gray8,
                gray.into_raw().into(),
            )
        }
    };
    Ok(Frame {
        camera: CameraId(0),
        sequence: 0,
        t_capture: planned.t_capture,
        width_px,
        height_px,
        format,
        source_sequence: None,
        data,
    })
}

/// JPEG markers (ITU-T T.81, table B.1) the size reader needs.
mod marker {
    /// Start of image.
    pub const SOI: u8 = 0xD8;
    /// End of image.
    pub const EOI: u8 = 0xD9;
    /// Start of scan: entropy-coded data follows, so a frame header must have come before.
    pub const SOS: u8 = 0xDA;
    /// Temporary private use in arithmetic coding; stands alone.
    pub const TEM: u8 = 0x01;
    /// Restart markers stand alone.
    pub const RST: std::ops::RangeInclusive<u8> = 0xD0..=0xD7;
    /// SOF0 to SOF15 ...
    pub const SOF: std::ops::RangeInclusive<u8> = 0xC0..=0xCF;
    /// ... except these in that range: define Huffman tables, JPEG extension, define arithmetic
    /// conditioning.
    pub const NOT_SOF: [u8; 3] = [0xC4, 0xC8, 0xCC];
}

/// Width and height in pixels of a JPEG, from its first frame header (SOF0–SOF15); `None` if the
/// bytes are not a JPEG, are cut short before it, or the header gives a zero size (height defined
/// later by a DNL marker, which webcams do not use).
pub fn jpeg_size_px(bytes: &[u8]) -> Option<(u32, u32)> {
    if bytes.get(..2)? != [0xFF, marker::SOI] {
        return None;
    }
    let mut at = 2;
    loop {
        if *bytes.get(at)? != 0xFF {
            return None;
        }
        // Any number of 0xFF fill bytes may precede a marker (T.81 B.1.1.2).
        let mut code_at = at + 1;
        while *bytes.get(code_at)? == 0xFF {
            code_at += 1;
        }
        let code = *bytes.get(code_at)?;
        let segment_at = code_at + 1;
        if code == marker::SOI || code == marker::TEM || marker::RST.contains(&code) {
            at = segment_at;
            continue;
        }
        if code == marker::EOI || code == marker::SOS {
            return None;
        }
        // A segment: a big-endian length that counts itself, then the parameters.
        let &[length_hi, length_lo] = bytes.get(segment_at..segment_at + 2)? else {
            return None;
        };
        let length = usize::from(u16::from_be_bytes([length_hi, length_lo]));
        if marker::SOF.contains(&code) && !marker::NOT_SOF.contains(&code) {
            // Sample precision (1 byte), number of lines (2), samples per line (2).
            let &[_precision, h_hi, h_lo, w_hi, w_lo] =
                bytes.get(segment_at + 2..segment_at + 7)?
            else {
                return None;
            };
            let height_px = u32::from(u16::from_be_bytes([h_hi, h_lo]));
            let width_px = u32::from(u16::from_be_bytes([w_hi, w_lo]));
            return (width_px > 0 && height_px > 0).then_some((width_px, height_px));
        }
        if length < 2 {
            return None;
        }
        at = segment_at.checked_add(length)?;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use std::io::Cursor;
    use std::sync::atomic::{AtomicU64, Ordering};

    use image::{GrayImage, ImageFormat, Luma, Rgb, RgbImage};

    use super::*;

    /// A fresh folder under the system's temporary directory, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(name: &str) -> Self {
            static COUNTER: AtomicU64 = AtomicU64::new(0);
            let unique = COUNTER.fetch_add(1, Ordering::Relaxed);
            let dir = std::env::temp_dir().join(format!(
                "yardmaster-frames-{name}-{}-{unique}",
                std::process::id()
            ));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }

        fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
            let path = self.0.join(name);
            std::fs::write(&path, bytes).unwrap();
            path
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// A grey gradient `width_px` × `height_px`, shifted by `tag` so frames differ.
    fn gray(width_px: u32, height_px: u32, tag: u8) -> GrayImage {
        GrayImage::from_fn(width_px, height_px, |x, y| {
            Luma([tag.wrapping_add(u8::try_from((x * 16 + y * 8) % 256).unwrap())])
        })
    }

    fn encoded(image: &GrayImage, format: ImageFormat) -> Vec<u8> {
        let mut bytes = Cursor::new(Vec::new());
        image.write_to(&mut bytes, format).unwrap();
        bytes.into_inner()
    }

    fn jpeg(width_px: u32, height_px: u32, tag: u8) -> Vec<u8> {
        encoded(&gray(width_px, height_px, tag), ImageFormat::Jpeg)
    }

    fn all_frames(source: &mut FramesDir) -> Vec<Frame> {
        std::iter::from_fn(|| source.next_frame().unwrap()).collect()
    }

    #[test]
    fn jpegs_are_passed_on_in_file_name_order_at_the_fixed_rate() {
        let dir = TempDir::new("rate");
        let files: Vec<Vec<u8>> = (0..3).map(|i| jpeg(8, 6, i * 40)).collect();
        // Written out of order: the listing order must not matter.
        for i in [2, 0, 1] {
            dir.write(&format!("frame_{i:03}.jpg"), &files[i]);
        }
        dir.write("notes.txt", b"not a frame");
        let mut source = FramesDir::open(&dir.0, &FramesDirOptions::default()).unwrap();
        assert_eq!((source.len(), source.remaining()), (3, 3));
        let frames = all_frames(&mut source);
        let times: Vec<i64> = frames.iter().map(|f| f.t_capture.t_ns).collect();
        assert_eq!(times, [0, 33_333_333, 66_666_667]);
        for (i, frame) in frames.iter().enumerate() {
            assert_eq!(frame.sequence, u64::try_from(i).unwrap());
            assert_eq!(frame.format, PixelFormat::Jpeg);
            assert_eq!((frame.width_px, frame.height_px), (8, 6));
            assert_eq!(&*frame.data, &files[i][..]);
            assert_eq!(frame.camera, CameraId(0));
        }
        assert_eq!(source.next_frame().unwrap(), None);
        assert_eq!(source.remaining(), 0);
    }

    #[test]
    fn the_rate_option_sets_the_frame_times() {
        let dir = TempDir::new("rate10");
        dir.write("a.JPG", &jpeg(4, 4, 0));
        dir.write("b.jpeg", &jpeg(4, 4, 1));
        let options = FramesDirOptions {
            camera: CameraId(2),
            rate_hz: 10.0,
        };
        let mut source = FramesDir::open(&dir.0, &options).unwrap();
        let frames = all_frames(&mut source);
        let times: Vec<Timestamp> = frames.iter().map(|f| f.t_capture).collect();
        assert_eq!(times, [Timestamp::ZERO, Timestamp::from_ms(100)]);
        assert!(frames.iter().all(|f| f.camera == CameraId(2)));
        for rate_hz in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let options = FramesDirOptions {
                rate_hz,
                ..FramesDirOptions::default()
            };
            assert!(matches!(
                FramesDir::open(&dir.0, &options),
                Err(FramesDirError::BadRate { .. })
            ));
        }
    }

    #[test]
    fn pngs_are_decoded_to_gray() {
        let dir = TempDir::new("png");
        let gray_frame = gray(5, 3, 7);
        dir.write("f0.png", &encoded(&gray_frame, ImageFormat::Png));
        let rgb = RgbImage::from_pixel(2, 2, Rgb([90, 90, 90]));
        let mut rgb_png = Cursor::new(Vec::new());
        rgb.write_to(&mut rgb_png, ImageFormat::Png).unwrap();
        dir.write("f1.png", rgb_png.get_ref());
        let mut source = FramesDir::open(&dir.0, &FramesDirOptions::default()).unwrap();
        let frames = all_frames(&mut source);
        assert_eq!(frames[0].format, PixelFormat::Gray8);
        assert_eq!((frames[0].width_px, frames[0].height_px), (5, 3));
        assert_eq!(&*frames[0].data, gray_frame.as_raw().as_slice());
        assert_eq!((frames[1].width_px, frames[1].height_px), (2, 2));
        assert_eq!(&*frames[1].data, &[90; 4]);
    }

    #[test]
    fn frames_are_read_by_content_whatever_their_names() {
        let dir = TempDir::new("content");
        let gray_frame = gray(6, 4, 3);
        // A PNG named .jpg is decoded, a JPEG named .png passed on, PGM, BMP and TIFF decoded.
        dir.write("f0.jpg", &encoded(&gray_frame, ImageFormat::Png));
        dir.write("f1.png", &jpeg(3, 2, 0));
        dir.write("f2.pgm", &encoded(&gray_frame, ImageFormat::Pnm));
        dir.write("f3.bmp", &encoded(&gray_frame, ImageFormat::Bmp));
        dir.write("f4.tif", &encoded(&gray_frame, ImageFormat::Tiff));
        dir.write(
            "f5.png",
            &crate::fuzzing::png_header_claiming(20_000, 20_000),
        );
        let mut source = FramesDir::open(&dir.0, &FramesDirOptions::default()).unwrap();
        let first = source.next_frame().unwrap().unwrap();
        assert_eq!(first.format, PixelFormat::Gray8);
        assert_eq!(&*first.data, gray_frame.as_raw().as_slice());
        let second = source.next_frame().unwrap().unwrap();
        assert_eq!(
            (second.format, second.width_px, second.height_px),
            (PixelFormat::Jpeg, 3, 2)
        );
        for _ in 2..5 {
            let frame = source.next_frame().unwrap().unwrap();
            assert_eq!(&*frame.data, gray_frame.as_raw().as_slice());
        }
        let bomb = source.next_frame().unwrap_err().to_string();
        assert!(
            bomb.contains("f5.png") && bomb.contains("the PNG header claims 20000×20000 px"),
            "{bomb}"
        );
    }

    #[test]
    fn timestamps_come_from_frames_csv_and_select_the_camera() {
        let dir = TempDir::new("csv");
        for name in ["w_000.jpg", "w_001.jpg", "e_000.jpg", "e_001.jpg"] {
            dir.write(name, &jpeg(4, 2, 0));
        }
        dir.write(
            TIMESTAMPS_FILE,
            b"file,camera,t_capture_ns\r\n\
              w_000.jpg,0,1000\r\n\
              e_000.jpg,1,1500\r\n\
              w_001.jpg,0,34000\r\n\
              \r\n\
              e_001.jpg,1,34500\r\n",
        );
        let options = FramesDirOptions {
            camera: CameraId(1),
            ..FramesDirOptions::default()
        };
        let mut east = FramesDir::open(&dir.0, &options).unwrap();
        let frames = all_frames(&mut east);
        let got: Vec<(u64, i64, CameraId)> = frames
            .iter()
            .map(|f| (f.sequence, f.t_capture.t_ns, f.camera))
            .collect();
        assert_eq!(got, [(0, 1500, CameraId(1)), (1, 34500, CameraId(1))]);
        assert_eq!(east.camera(), CameraId(1));

        let options = FramesDirOptions {
            camera: CameraId(5),
            ..FramesDirOptions::default()
        };
        let error = FramesDir::open(&dir.0, &options).unwrap_err();
        assert!(
            matches!(&error, FramesDirError::NoFramesForCamera { camera: 5, present, .. } if *present == [0, 1]),
            "{error}"
        );
    }

    /// The error `FramesDir::open` gives for a folder of three JPEGs with `csv` as frames.csv.
    fn csv_error(csv: &str) -> FileError<TimestampsProblem> {
        let dir = TempDir::new("csv-error");
        for name in ["f0.jpg", "f1.jpg", "f2.jpg"] {
            dir.write(name, &jpeg(2, 2, 0));
        }
        dir.write(TIMESTAMPS_FILE, csv.as_bytes());
        match FramesDir::open(&dir.0, &FramesDirOptions::default()) {
            Err(FramesDirError::Timestamps(e)) => e,
            other => panic!("expected a timestamps error, got {other:?}"),
        }
    }

    #[test]
    fn timestamp_rows_naming_missing_or_repeated_files_are_errors_at_their_line() {
        let unknown = csv_error("file,camera,t_capture_ns\nf0.jpg,0,0\nf9.jpg,0,1\n");
        assert_eq!(unknown.line, 3);
        assert_eq!(unknown.problem, TimestampsProblem::UnknownFile);
        assert!(unknown.file.ends_with(TIMESTAMPS_FILE));
        let message = unknown.to_string();
        assert!(
            message.contains(":3: file \"f9.jpg\": no image"),
            "{message}"
        );

        let duplicate =
            csv_error("file,camera,t_capture_ns\nf0.jpg,0,0\nf1.jpg,0,1\nf0.jpg,0,2\nf2.jpg,0,3\n");
        assert_eq!(duplicate.line, 4);
        assert_eq!(
            duplicate.problem,
            TimestampsProblem::Duplicate { first_line: 2 }
        );
    }

    #[test]
    fn times_that_do_not_increase_per_camera_are_errors_at_their_line() {
        // Camera 1's single frame between them does not matter; camera 0 goes back in time.
        let error =
            csv_error("file,camera,t_capture_ns\nf0.jpg,0,500\nf1.jpg,1,100\nf2.jpg,0,500\n");
        assert_eq!(error.line, 4);
        assert_eq!(
            error.problem,
            TimestampsProblem::NotIncreasing {
                camera: 0,
                t_ns: 500,
                previous_file: "f0.jpg".to_owned(),
                previous_t_ns: 500,
                previous_line: 2,
            }
        );
        assert!(
            error
                .to_string()
                .contains("not after 500 of f0.jpg (line 2)")
        );
    }

    #[test]
    fn malformed_timestamp_files_are_errors_at_their_line() {
        let header = csv_error("file,t_ns\nf0.jpg,0\n");
        assert_eq!(header.line, 1);
        assert!(matches!(header.problem, TimestampsProblem::Header { .. }));
        assert_eq!(csv_error("\n  \n").problem, TimestampsProblem::Empty);
        let fields = csv_error("file,camera,t_capture_ns\nf0.jpg,0\n");
        assert_eq!(
            (fields.line, fields.problem),
            (2, TimestampsProblem::FieldCount { found: 2 })
        );
        let camera = csv_error("file,camera,t_capture_ns\nf0.jpg,west,0\n");
        assert!(matches!(
            camera.problem,
            TimestampsProblem::BadCamera { .. }
        ));
        let time = csv_error("file,camera,t_capture_ns\nf0.jpg,0,1.5e9\n");
        assert_eq!(time.line, 2);
        assert!(matches!(time.problem, TimestampsProblem::BadTime { value } if value == "1.5e9"));
    }

    #[test]
    fn an_image_missing_from_frames_csv_is_an_error_naming_it() {
        let dir = TempDir::new("unlisted");
        dir.write("f0.jpg", &jpeg(2, 2, 0));
        dir.write("f1.jpg", &jpeg(2, 2, 0));
        dir.write(TIMESTAMPS_FILE, b"file,camera,t_capture_ns\nf0.jpg,0,0\n");
        let error = FramesDir::open(&dir.0, &FramesDirOptions::default()).unwrap_err();
        assert!(matches!(&error, FramesDirError::Unlisted { file, .. } if file == "f1.jpg"));
    }

    #[test]
    fn folders_without_images_are_errors_naming_them() {
        let empty = TempDir::new("empty");
        let error = FramesDir::open(&empty.0, &FramesDirOptions::default()).unwrap_err();
        assert!(matches!(error, FramesDirError::NoImages { .. }));
        assert!(error.to_string().contains(&empty.0.display().to_string()));

        let no_images = TempDir::new("no-images");
        no_images.write("readme.txt", b"frames go here");
        no_images.write(TIMESTAMPS_FILE, b"file,camera,t_capture_ns\n");
        assert!(matches!(
            FramesDir::open(&no_images.0, &FramesDirOptions::default()),
            Err(FramesDirError::NoImages { .. })
        ));

        let missing = empty.0.join("does-not-exist");
        let error = FramesDir::open(&missing, &FramesDirOptions::default()).unwrap_err();
        assert!(matches!(error, FramesDirError::ReadDir { .. }));
        assert!(error.to_string().contains("does-not-exist"));
    }

    #[test]
    fn unreadable_frames_are_errors_naming_the_file_and_playback_goes_on() {
        let dir = TempDir::new("unreadable");
        // A folder under an image's name cannot be read as a file, whoever runs the test.
        std::fs::create_dir(dir.0.join("f0.jpg")).unwrap();
        dir.write("f1.jpg", b"\xFF\xD8 no frame header here");
        dir.write("f2.png", b"not a png");
        dir.write("f3.jpg", &jpeg(3, 2, 0));
        let mut source = FramesDir::open(&dir.0, &FramesDirOptions::default()).unwrap();

        let error = source.next_frame().unwrap_err();
        assert!(matches!(error, FramesDirError::ReadFrame { .. }));
        assert!(error.to_string().contains("f0.jpg"), "{error}");
        let error = source.poll_frame().unwrap_err();
        assert!(
            matches!(&error, SeamError::Device { message } if message.contains("f1.jpg")),
            "{error}"
        );
        let error = source.next_frame().unwrap_err();
        assert!(matches!(error, FramesDirError::BadImage { .. }));
        assert!(error.to_string().contains("f2.png"), "{error}");
        let frame = source.next_frame().unwrap().unwrap();
        assert_eq!((frame.sequence, frame.width_px, frame.height_px), (3, 3, 2));
    }

    #[test]
    fn jpeg_size_is_read_from_the_frame_header() {
        assert_eq!(jpeg_size_px(&jpeg(17, 9, 0)), Some((17, 9)));
        // SOI, fill bytes, an APP0 segment, then a progressive SOF2 for 3840 × 2160.
        let progressive = [
            0xFF, 0xD8, 0xFF, 0xFF, 0xE0, 0x00, 0x04, 0xAA, 0xBB, 0xFF, 0xC2, 0x00, 0x0B, 0x08,
            0x08, 0x70, 0x0F, 0x00, 0x01, 0x01, 0x11, 0x00,
        ];
        assert_eq!(jpeg_size_px(&progressive), Some((3840, 2160)));
        // A DHT segment (0xC4) is in the SOF range but is not a frame header.
        let dht_first = [
            0xFF, 0xD8, 0xFF, 0xC4, 0x00, 0x04, 0x00, 0x00, 0xFF, 0xC0, 0x00, 0x0B, 0x08, 0x00,
            0x02, 0x00, 0x03, 0x01, 0x01, 0x11, 0x00,
        ];
        assert_eq!(jpeg_size_px(&dht_first), Some((3, 2)));
        for cut in 0..progressive.len() - 5 {
            assert_eq!(jpeg_size_px(&progressive[..cut]), None, "cut at {cut}");
        }
        assert_eq!(jpeg_size_px(b"\x89PNG\r\n"), None);
        assert_eq!(jpeg_size_px(&[0xFF, 0xD8, 0xFF, 0xDA, 0x00, 0x02]), None);
        assert_eq!(jpeg_size_px(&[0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x00]), None);
    }
}
