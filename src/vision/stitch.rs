//! Stitching the two ceiling views into one panorama in yard-aligned coordinates, through a table
//! computed once at calibration time, so that stitching a frame pair costs one table lookup (and a
//! bilinear sample) per panorama pixel.
//!
//! # Geometry
//!
//! The panorama is a grid on the horizontal plane `z = plane_z_mm` of the yard frame (the plate):
//! pixel `(column, row)` is the yard point `(origin_x + column·mm_per_px, origin_y − row·mm_per_px)`,
//! so the picture has yard +x to the right and yard +y up, as the plan is drawn.
//!
//! - The **reference** camera (the one the homography maps *to*) is placed by its plate pose: a yard
//!   point goes to its camera frame, to normalised coordinates, through its lens to a pixel.
//! - The **other** camera is placed by the overlap homography `h`, as in the seed: the yard point's
//!   *undistorted* pixel in the reference camera (its pinhole image with the reference's own K) is
//!   mapped by `h⁻¹` to the undistorted pixel of the other camera, then through that camera's lens.
//!   The homography comes from SURF matches between the two views (stitch.toml); where the two
//!   views overlap they are blended with weights that fall off towards each image's border
//!   (feathering), so no seam shows where one camera's pixels end.
//!
//! A lens model holds only inside the field of view it was fitted on: beyond it the Brown–Conrady
//! polynomial folds back and would map far-away points into the image. A ray is therefore imaged
//! only when its undistorted radius lies within the radius of the image's own corners (with
//! [`FIELD_OF_VIEW_MARGIN`]).

use nalgebra::{Matrix3, Point3, Vector3};

use crate::vision::camera::{CameraModel, Intrinsics, Pose};

/// Factor on the largest undistorted radius of the image border within which rays are imaged.
pub const FIELD_OF_VIEW_MARGIN: f64 = 1.02;

/// Points sampled along each side of the image border to find its largest undistorted radius.
const BORDER_SAMPLES_PER_SIDE: u32 = 32;

/// Fixed-point scale of the bilinear fractions and blend weights in the table.
const FIXED_POINT_ONE: u32 = 256;

/// Side of the square tiles the panorama is stitched in.
const STITCH_TILE_PX: usize = 128;

/// Grey value of panorama pixels no camera sees.
pub const UNSEEN_GRAY: u8 = 0;

/// Errors of building a stitch table and of stitching.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StitchError {
    /// The panorama grid is empty, too large, or has a non-positive or non-finite scale.
    #[error(
        "panorama grid {width_px}×{height_px} at {mm_per_px} mm/px is not usable (each side 1 to {max_side_px} px, scale positive)"
    )]
    BadGrid {
        width_px: u32,
        height_px: u32,
        mm_per_px: f64,
        max_side_px: u32,
    },
    /// The homography between the views cannot be inverted.
    #[error("the overlap homography is singular or not finite")]
    SingularHomography,
    /// A camera's image is smaller than 2×2 pixels, too small to sample bilinearly.
    #[error("camera {camera} has a {width_px}×{height_px} image, too small to stitch")]
    TinyImage {
        camera: usize,
        width_px: u32,
        height_px: u32,
    },
    /// A camera's lens cannot be inverted at its image border.
    #[error("camera {camera}'s lens does not invert at its image border")]
    LensNotInvertible { camera: usize },
    /// A frame has a different size than its camera's model.
    #[error(
        "frame of camera {camera} holds {actual_len} bytes, the table expects {width_px}×{height_px}×{channels} = {expected_len}"
    )]
    FrameSizeMismatch {
        camera: usize,
        width_px: u32,
        height_px: u32,
        channels: usize,
        expected_len: usize,
        actual_len: usize,
    },
}

/// The panorama's grid on the plate (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanoramaGrid {
    /// Yard point (mm) of the centre of pixel (0, 0), the top-left one.
    pub origin_yard_mm: [f64; 2],
    /// Side of one panorama pixel on the plate.
    pub mm_per_px: f64,
    pub width_px: u32,
    pub height_px: u32,
    /// Height of the plane the panorama shows (the plate surface: 0 in the yard frame).
    pub plane_z_mm: f64,
}

/// Largest panorama side accepted, in pixels (a 30 m yard at 1 mm per pixel).
pub const MAX_PANORAMA_SIDE_PX: u32 = 30_000;

impl PanoramaGrid {
    /// The grid covering the yard rectangle `[min, max]` at `mm_per_px`, on the plane `plane_z_mm`.
    #[must_use]
    pub fn covering(
        min_yard_mm: [f64; 2],
        max_yard_mm: [f64; 2],
        mm_per_px: f64,
        plane_z_mm: f64,
    ) -> Self {
        let side = |extent_mm: f64| -> u32 {
            let cells = (extent_mm / mm_per_px).ceil() + 1.0;
            if cells.is_finite() && cells >= 1.0 {
                cells.min(f64::from(u32::MAX)) as u32
            } else {
                0
            }
        };
        Self {
            origin_yard_mm: [min_yard_mm[0], max_yard_mm[1]],
            mm_per_px,
            width_px: side(max_yard_mm[0] - min_yard_mm[0]),
            height_px: side(max_yard_mm[1] - min_yard_mm[1]),
            plane_z_mm,
        }
    }

    /// Yard point of the centre of panorama pixel `(column, row)`.
    #[must_use]
    pub fn yard_of_pixel(&self, column: f64, row: f64) -> [f64; 3] {
        [
            self.origin_yard_mm[0] + column * self.mm_per_px,
            self.origin_yard_mm[1] - row * self.mm_per_px,
            self.plane_z_mm,
        ]
    }

    /// Panorama pixel (fractional) of a yard point's x, y.
    #[must_use]
    pub fn pixel_of_yard(&self, yard_mm: [f64; 2]) -> [f64; 2] {
        [
            (yard_mm[0] - self.origin_yard_mm[0]) / self.mm_per_px,
            (self.origin_yard_mm[1] - yard_mm[1]) / self.mm_per_px,
        ]
    }

    fn check(&self) -> Result<(), StitchError> {
        let usable_side = |side: u32| (1..=MAX_PANORAMA_SIDE_PX).contains(&side);
        let finite =
            self.origin_yard_mm.iter().all(|v| v.is_finite()) && self.plane_z_mm.is_finite();
        if usable_side(self.width_px)
            && usable_side(self.height_px)
            && self.mm_per_px.is_finite()
            && self.mm_per_px > 0.0
            && finite
        {
            Ok(())
        } else {
            Err(StitchError::BadGrid {
                width_px: self.width_px,
                height_px: self.height_px,
                mm_per_px: self.mm_per_px,
                max_side_px: MAX_PANORAMA_SIDE_PX,
            })
        }
    }
}

/// Every how many panorama pixels [`StitchTable::overlap_correlation`] samples.
pub const OVERLAP_SAMPLE_STEP: usize = 7;

/// Fewest blended samples [`StitchTable::overlap_correlation`] judges from.
pub const MIN_OVERLAP_SAMPLES: usize = 100;

/// One bilinear sample of one camera's frame: the top-left neighbour's index and the fractions
/// towards the right and lower neighbours, in 1/256.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Tap {
    /// `row · width + column` of the top-left neighbour; the right and lower neighbours exist.
    index: u32,
    frac_u: u16,
    frac_v: u16,
}

/// What a panorama pixel is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    Unseen,
    /// One camera (0 = reference, 1 = other).
    Single {
        camera: u8,
        tap: Tap,
    },
    /// Both cameras, the reference weighted `weight_reference / 256`.
    Blend {
        reference: Tap,
        other: Tap,
        weight_reference: u16,
    },
}

/// The precomputed stitch of a frame pair (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct StitchTable {
    grid: PanoramaGrid,
    /// Image sizes `[reference, other]`, width and height.
    frame_sizes_px: [[u32; 2]; 2],
    sources: Vec<Source>,
}

/// How much of the panorama each camera covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Coverage {
    pub reference_only_px: usize,
    pub other_only_px: usize,
    pub blended_px: usize,
    pub unseen_px: usize,
}

/// A calibrated camera as the stitch needs it.
#[derive(Debug, Clone, Copy)]
pub struct StitchCamera<'a> {
    pub model: &'a CameraModel,
    /// Only the reference camera's pose is used.
    pub pose: &'a Pose,
}

/// The lens's usable field: the largest undistorted radius of the image border, with margin.
fn field_radius_limit(model: &CameraModel, camera: usize) -> Result<f64, StitchError> {
    let width = f64::from(model.intrinsics.width_px.saturating_sub(1));
    let height = f64::from(model.intrinsics.height_px.saturating_sub(1));
    let mut largest = 0.0_f64;
    for i in 0..=BORDER_SAMPLES_PER_SIDE {
        let t = f64::from(i) / f64::from(BORDER_SAMPLES_PER_SIDE);
        for pixel in [
            [t * width, 0.0],
            [t * width, height],
            [0.0, t * height],
            [width, t * height],
        ] {
            let [x, y, z] = model
                .unproject(pixel)
                .map_err(|_| StitchError::LensNotInvertible { camera })?;
            if z <= 0.0 {
                // A ray beyond 90°: a pinhole radius cannot bound it.
                return Ok(f64::INFINITY);
            }
            largest = largest.max((x / z).hypot(y / z));
        }
    }
    Ok(largest * FIELD_OF_VIEW_MARGIN)
}

/// Pixel of undistorted normalised coordinates, when inside the lens's field and the image.
fn pixel_within_field(
    model: &CameraModel,
    radius_limit: f64,
    normalised: [f64; 2],
) -> Option<[f64; 2]> {
    let radius = normalised[0].hypot(normalised[1]);
    if radius.is_nan() || radius > radius_limit {
        return None;
    }
    let pixel = model.pixel_from_normalised(model.distort(normalised));
    let width = f64::from(model.intrinsics.width_px) - 1.0;
    let height = f64::from(model.intrinsics.height_px) - 1.0;
    let inside = (0.0..=width).contains(&pixel[0]) && (0.0..=height).contains(&pixel[1]);
    inside.then_some(pixel)
}

/// Distance of a pixel to its image's border, in pixels (the feathering weight).
fn border_distance_px(model: &CameraModel, pixel: [f64; 2]) -> f64 {
    let width = f64::from(model.intrinsics.width_px) - 1.0;
    let height = f64::from(model.intrinsics.height_px) - 1.0;
    pixel[0]
        .min(width - pixel[0])
        .min(pixel[1])
        .min(height - pixel[1])
        .max(0.0)
}

/// The bilinear tap of a pixel known to lie inside a `width × height` image (width, height ≥ 2).
fn tap_of(pixel: [f64; 2], width_px: u32, height_px: u32) -> Tap {
    let max_u = f64::from(width_px - 2);
    let max_v = f64::from(height_px - 2);
    let column = pixel[0].floor().clamp(0.0, max_u);
    let row = pixel[1].floor().clamp(0.0, max_v);
    let fraction = |offset: f64| -> u16 {
        (offset.clamp(0.0, 1.0) * f64::from(FIXED_POINT_ONE)).round() as u16
    };
    Tap {
        index: row as u32 * width_px + column as u32,
        frac_u: fraction(pixel[0] - column),
        frac_v: fraction(pixel[1] - row),
    }
}

impl StitchTable {
    /// Builds the table: for every panorama pixel, where each camera sees its yard point.
    ///
    /// `h_reference_from_other` maps undistorted pixels of `other` to undistorted pixels of
    /// `reference` (each with its own camera matrix K), as stitch.toml stores it.
    ///
    /// # Errors
    ///
    /// [`StitchError`] for an unusable grid, a singular homography, an image under 2×2 pixels or a
    /// lens that does not invert at its border.
    pub fn build(
        grid: &PanoramaGrid,
        reference: StitchCamera<'_>,
        other: &CameraModel,
        h_reference_from_other: &Matrix3<f64>,
    ) -> Result<Self, StitchError> {
        grid.check()?;
        let h_other_from_reference = h_reference_from_other
            .try_inverse()
            .filter(|h| h.iter().all(|v| v.is_finite()))
            .ok_or(StitchError::SingularHomography)?;
        let models = [reference.model, other];
        for (camera, model) in models.iter().enumerate() {
            let (width_px, height_px) = (model.intrinsics.width_px, model.intrinsics.height_px);
            if width_px < 2 || height_px < 2 {
                return Err(StitchError::TinyImage {
                    camera,
                    width_px,
                    height_px,
                });
            }
        }
        let limits = [
            field_radius_limit(reference.model, 0)?,
            field_radius_limit(other, 1)?,
        ];
        let camera_from_yard = reference.pose.camera_from_yard();
        let k_reference = &reference.model.intrinsics;
        let k_other = &other.intrinsics;

        let pixel_count = grid.width_px as usize * grid.height_px as usize;
        let mut sources = Vec::with_capacity(pixel_count);
        for row in 0..grid.height_px {
            for column in 0..grid.width_px {
                let [x, y, z] = grid.yard_of_pixel(f64::from(column), f64::from(row));
                let in_reference = camera_from_yard * Point3::new(x, y, z);
                let mut seen: [Option<[f64; 2]>; 2] = [None, None];
                if in_reference.z > 0.0 {
                    let normalised = [
                        in_reference.x / in_reference.z,
                        in_reference.y / in_reference.z,
                    ];
                    seen[0] = pixel_within_field(reference.model, limits[0], normalised);
                    let undistorted_reference = k_reference.pixel_from_normalised(normalised);
                    let mapped = h_other_from_reference
                        * Vector3::new(undistorted_reference[0], undistorted_reference[1], 1.0);
                    if mapped.z.abs() > f64::EPSILON {
                        let undistorted_other = [mapped.x / mapped.z, mapped.y / mapped.z];
                        let normalised_other = k_other.normalised_from_pixel(undistorted_other);
                        seen[1] = pixel_within_field(other, limits[1], normalised_other);
                    }
                }
                let tap = |camera: usize, pixel: [f64; 2]| {
                    let model = models[camera];
                    tap_of(pixel, model.intrinsics.width_px, model.intrinsics.height_px)
                };
                let source = match seen {
                    [None, None] => Source::Unseen,
                    [Some(pixel), None] => Source::Single {
                        camera: 0,
                        tap: tap(0, pixel),
                    },
                    [None, Some(pixel)] => Source::Single {
                        camera: 1,
                        tap: tap(1, pixel),
                    },
                    [Some(pixel_reference), Some(pixel_other)] => {
                        let d_reference = border_distance_px(reference.model, pixel_reference);
                        let d_other = border_distance_px(other, pixel_other);
                        let total = d_reference + d_other;
                        let weight = if total > 0.0 {
                            d_reference / total
                        } else {
                            0.5
                        };
                        Source::Blend {
                            reference: tap(0, pixel_reference),
                            other: tap(1, pixel_other),
                            weight_reference: (weight * f64::from(FIXED_POINT_ONE)).round() as u16,
                        }
                    }
                };
                sources.push(source);
            }
        }
        Ok(Self {
            grid: *grid,
            frame_sizes_px: [
                [k_reference.width_px, k_reference.height_px],
                [k_other.width_px, k_other.height_px],
            ],
            sources,
        })
    }

    /// The panorama grid.
    #[must_use]
    pub fn grid(&self) -> &PanoramaGrid {
        &self.grid
    }

    /// How many panorama pixels each camera covers.
    #[must_use]
    pub fn coverage(&self) -> Coverage {
        let mut coverage = Coverage {
            reference_only_px: 0,
            other_only_px: 0,
            blended_px: 0,
            unseen_px: 0,
        };
        for source in &self.sources {
            match source {
                Source::Unseen => coverage.unseen_px += 1,
                Source::Single { camera: 0, .. } => coverage.reference_only_px += 1,
                Source::Single { .. } => coverage.other_only_px += 1,
                Source::Blend { .. } => coverage.blended_px += 1,
            }
        }
        coverage
    }

    /// Stitches an 8-bit grey frame pair (row-major, one byte per pixel) into `panorama`
    /// (`width × height` bytes of the grid).
    ///
    /// # Errors
    ///
    /// [`StitchError::FrameSizeMismatch`] when a frame or the output has the wrong size.
    pub fn stitch_gray8_into(
        &self,
        reference: &[u8],
        other: &[u8],
        panorama: &mut [u8],
    ) -> Result<(), StitchError> {
        self.stitch_into::<1>(reference, other, panorama)
    }

    /// As [`StitchTable::stitch_gray8_into`], allocating the panorama.
    ///
    /// # Errors
    ///
    /// [`StitchError::FrameSizeMismatch`] when a frame has the wrong size.
    pub fn stitch_gray8(&self, reference: &[u8], other: &[u8]) -> Result<Vec<u8>, StitchError> {
        let mut panorama = vec![UNSEEN_GRAY; self.sources.len()];
        self.stitch_into::<1>(reference, other, &mut panorama)?;
        Ok(panorama)
    }

    /// Stitches an interleaved 8-bit RGB frame pair; the panorama is RGB too.
    ///
    /// # Errors
    ///
    /// [`StitchError::FrameSizeMismatch`] when a frame has the wrong size.
    pub fn stitch_rgb8(&self, reference: &[u8], other: &[u8]) -> Result<Vec<u8>, StitchError> {
        let mut panorama = vec![UNSEEN_GRAY; self.sources.len() * 3];
        self.stitch_into::<3>(reference, other, &mut panorama)?;
        Ok(panorama)
    }

    /// How well two grey frames agree where both cameras see the plate: the normalised
    /// cross-correlation (−1 … 1, blind to gain and offset) of the reference's and the other's
    /// samples over every [`OVERLAP_SAMPLE_STEP`]-th blended pixel. `None` when fewer than
    /// [`MIN_OVERLAP_SAMPLES`] pixels are blended or either side is uniform there. Frames of the
    /// calibrated cameras taken together agree closely; frames given the wrong way round do not.
    ///
    /// # Errors
    ///
    /// [`StitchError::FrameSizeMismatch`] when a frame has the wrong size.
    pub fn overlap_correlation(
        &self,
        reference: &[u8],
        other: &[u8],
    ) -> Result<Option<f64>, StitchError> {
        self.check_len(0, 1, reference.len())?;
        self.check_len(1, 1, other.len())?;
        let sample = |frame: &[u8], width: usize, tap: Tap| -> f64 {
            let at = |offset: usize| {
                f64::from(frame.get(tap.index as usize + offset).copied().unwrap_or(0))
            };
            let fu = f64::from(tap.frac_u) / f64::from(FIXED_POINT_ONE);
            let fv = f64::from(tap.frac_v) / f64::from(FIXED_POINT_ONE);
            let top = at(0) * (1.0 - fu) + at(1) * fu;
            let bottom = at(width) * (1.0 - fu) + at(width + 1) * fu;
            top * (1.0 - fv) + bottom * fv
        };
        let widths = [
            self.frame_sizes_px[0][0] as usize,
            self.frame_sizes_px[1][0] as usize,
        ];
        let pairs: Vec<(f64, f64)> = self
            .sources
            .iter()
            .step_by(OVERLAP_SAMPLE_STEP)
            .filter_map(|source| match *source {
                Source::Blend {
                    reference: a,
                    other: b,
                    ..
                } => Some((sample(reference, widths[0], a), sample(other, widths[1], b))),
                _ => None,
            })
            .collect();
        if pairs.len() < MIN_OVERLAP_SAMPLES {
            return Ok(None);
        }
        let n = pairs.len() as f64;
        let mean_a = pairs.iter().map(|p| p.0).sum::<f64>() / n;
        let mean_b = pairs.iter().map(|p| p.1).sum::<f64>() / n;
        let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
        for (a, b) in &pairs {
            ab += (a - mean_a) * (b - mean_b);
            aa += (a - mean_a) * (a - mean_a);
            bb += (b - mean_b) * (b - mean_b);
        }
        let denominator = (aa * bb).sqrt();
        Ok((denominator > 0.0).then(|| ab / denominator))
    }

    fn check_len(&self, camera: usize, channels: usize, len: usize) -> Result<(), StitchError> {
        let [width_px, height_px] = match camera {
            0 | 1 => self.frame_sizes_px[camera],
            _ => [self.grid.width_px, self.grid.height_px],
        };
        let expected_len = width_px as usize * height_px as usize * channels;
        if len == expected_len {
            Ok(())
        } else {
            Err(StitchError::FrameSizeMismatch {
                camera,
                width_px,
                height_px,
                channels,
                expected_len,
                actual_len: len,
            })
        }
    }

    fn stitch_into<const CHANNELS: usize>(
        &self,
        reference: &[u8],
        other: &[u8],
        panorama: &mut [u8],
    ) -> Result<(), StitchError> {
        self.check_len(0, CHANNELS, reference.len())?;
        self.check_len(1, CHANNELS, other.len())?;
        // The output as "camera 2": the grid's own size.
        self.check_len(2, CHANNELS, panorama.len())?;
        let frames = [reference, other];
        let widths = [
            self.frame_sizes_px[0][0] as usize,
            self.frame_sizes_px[1][0] as usize,
        ];
        // Every tap's four neighbours lie inside its frame (tap_of clamps to width − 2, height − 2),
        // and the frame lengths were checked: `get` never misses, the fallback is unreachable.
        let sample = |camera: usize, tap: Tap, channel: usize| -> u32 {
            let frame = frames[camera];
            let width = widths[camera];
            let at = |offset: usize| -> u32 {
                frame
                    .get((tap.index as usize + offset) * CHANNELS + channel)
                    .map_or(0, |&v| u32::from(v))
            };
            let (fu, fv) = (u32::from(tap.frac_u), u32::from(tap.frac_v));
            let top = at(0) * (FIXED_POINT_ONE - fu) + at(1) * fu;
            let bottom = at(width) * (FIXED_POINT_ONE - fu) + at(width + 1) * fu;
            // In 1/65536.
            top * (FIXED_POINT_ONE - fv) + bottom * fv
        };
        const HALF: u32 = FIXED_POINT_ONE * FIXED_POINT_ONE / 2;
        const SHIFT: u32 = 16;
        // Tile by tile: a tile's pixels sample a compact patch of each frame, which stays in cache
        // (row by row, the panorama's rows run down the frames' columns for cameras turned 90°).
        let width = self.grid.width_px as usize;
        let height = self.grid.height_px as usize;
        for tile_top in (0..height).step_by(STITCH_TILE_PX) {
            for tile_left in (0..width).step_by(STITCH_TILE_PX) {
                let tile_right = (tile_left + STITCH_TILE_PX).min(width);
                for row in tile_top..(tile_top + STITCH_TILE_PX).min(height) {
                    let span = row * width + tile_left..row * width + tile_right;
                    let (Some(sources), Some(outputs)) = (
                        self.sources.get(span.clone()),
                        panorama.get_mut(span.start * CHANNELS..span.end * CHANNELS),
                    ) else {
                        continue;
                    };
                    for (source, out) in sources.iter().zip(outputs.chunks_exact_mut(CHANNELS)) {
                        for (channel, value) in out.iter_mut().enumerate() {
                            *value = match *source {
                                Source::Unseen => UNSEEN_GRAY,
                                Source::Single { camera, tap } => {
                                    ((sample(usize::from(camera), tap, channel) + HALF) >> SHIFT)
                                        as u8
                                }
                                Source::Blend {
                                    reference,
                                    other,
                                    weight_reference,
                                } => {
                                    let w = u32::from(weight_reference);
                                    let a = (sample(0, reference, channel) + HALF) >> SHIFT;
                                    let b = (sample(1, other, channel) + HALF) >> SHIFT;
                                    ((a * w + b * (FIXED_POINT_ONE - w) + FIXED_POINT_ONE / 2) >> 8)
                                        as u8
                                }
                            };
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// The homography from the yard plane `z = plane_z_mm` (as `[x, y, 1]`, mm) to a camera's
/// undistorted pixels (its pinhole image with its own K): `K · Rᵀ · [e₁, e₂, (0, 0, z) − C]`, with
/// `R`, `C` the camera's `yard_from_camera` rotation and centre.
#[must_use]
pub fn undistorted_from_plane(
    intrinsics: &Intrinsics,
    pose: &Pose,
    plane_z_mm: f64,
) -> Matrix3<f64> {
    let k = intrinsics.camera_matrix();
    let rotation = pose.yard_from_camera.rotation.to_rotation_matrix();
    let centre = pose.yard_from_camera.translation.vector;
    let plane_from_centre = Matrix3::new(
        1.0,
        0.0,
        -centre.x,
        0.0,
        1.0,
        -centre.y,
        0.0,
        0.0,
        plane_z_mm - centre.z,
    );
    k * rotation.matrix().transpose() * plane_from_centre
}

/// The homography the plane `z = plane_z_mm` induces from `other`'s undistorted pixels to
/// `reference`'s, scaled so that its last entry is 1; `None` when a camera sees the plane edge-on.
#[must_use]
pub fn plane_homography(
    reference: (&Intrinsics, &Pose),
    other: (&Intrinsics, &Pose),
    plane_z_mm: f64,
) -> Option<Matrix3<f64>> {
    let to_reference = undistorted_from_plane(reference.0, reference.1, plane_z_mm);
    let to_other = undistorted_from_plane(other.0, other.1, plane_z_mm);
    let h = to_reference * to_other.try_inverse()?;
    let scale = h[(2, 2)];
    (scale.abs() > f64::EPSILON && h.iter().all(|v| v.is_finite())).then(|| h / scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::camera::{Distortion, Intrinsics};

    fn camera(width_px: u32, height_px: u32, k1: f64) -> CameraModel {
        CameraModel {
            intrinsics: Intrinsics {
                fx_px: 400.0,
                fy_px: 400.0,
                cx_px: f64::from(width_px - 1) / 2.0,
                cy_px: f64::from(height_px - 1) / 2.0,
                width_px,
                height_px,
            },
            distortion: Distortion::BrownConrady {
                k1,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        }
    }

    /// Two downward cameras 1 m up, 600 mm apart along x, no rotation between them, and the
    /// homography their plate poses induce between undistorted pixels.
    struct Pair {
        reference: CameraModel,
        reference_pose: Pose,
        other: CameraModel,
        other_pose: Pose,
        h_reference_from_other: Matrix3<f64>,
    }

    fn pair() -> Pair {
        let reference = camera(320, 240, -0.2);
        let other = camera(320, 240, -0.15);
        let reference_pose = Pose::from_yaw_pitch_roll_deg([0.0, 0.0, 1000.0], 0.0, 0.0, 0.0);
        let other_pose = Pose::from_yaw_pitch_roll_deg([600.0, 0.0, 1000.0], 0.0, 0.0, 0.0);
        // Both look straight down from 1 m with equal K: the plate homography is a pure shift of
        // 600 mm · f / 1 m = 240 px along image x.
        let shift_px = 600.0 * 400.0 / 1000.0;
        let h_reference_from_other = Matrix3::new(1.0, 0.0, shift_px, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        Pair {
            reference,
            reference_pose,
            other,
            other_pose,
            h_reference_from_other,
        }
    }

    fn grid() -> PanoramaGrid {
        PanoramaGrid::covering([-400.0, -250.0], [1000.0, 250.0], 5.0, 0.0)
    }

    /// A frame whose every pixel encodes the yard x it sees on the plate (x/8 + 100), so a stitched
    /// panorama pixel can be checked against its own yard point.
    fn frame_of_yard_x(model: &CameraModel, pose: &Pose) -> Vec<u8> {
        let (width, height) = (model.intrinsics.width_px, model.intrinsics.height_px);
        let mut frame = Vec::with_capacity((width * height) as usize);
        for row in 0..height {
            for column in 0..width {
                let value = pose
                    .ray_to_plane(model, [f64::from(column), f64::from(row)], 0.0)
                    .map_or(0.0, |[x, _, _]| x / 8.0 + 100.0);
                frame.push(value.round().clamp(0.0, 255.0) as u8);
            }
        }
        frame
    }

    #[test]
    fn every_stitched_pixel_shows_its_own_yard_point() {
        let pair = pair();
        let grid = grid();
        let table = StitchTable::build(
            &grid,
            StitchCamera {
                model: &pair.reference,
                pose: &pair.reference_pose,
            },
            &pair.other,
            &pair.h_reference_from_other,
        )
        .unwrap();
        let reference = frame_of_yard_x(&pair.reference, &pair.reference_pose);
        let other = frame_of_yard_x(&pair.other, &pair.other_pose);
        let panorama = table.stitch_gray8(&reference, &other).unwrap();
        let coverage = table.coverage();
        assert!(coverage.blended_px > 1000, "{coverage:?}");
        assert!(coverage.reference_only_px > 1000 && coverage.other_only_px > 1000);

        let mut checked = 0;
        for row in 0..grid.height_px {
            for column in 0..grid.width_px {
                let value = panorama[(row * grid.width_px + column) as usize];
                if value == UNSEEN_GRAY {
                    continue;
                }
                let [x, _, _] = grid.yard_of_pixel(f64::from(column), f64::from(row));
                let expected = x / 8.0 + 100.0;
                // One grey level is 8 mm; rounding twice and the bilinear sample give ≤ 1.5 levels.
                assert!(
                    (f64::from(value) - expected).abs() <= 1.5,
                    "pixel ({column}, {row}) at x = {x} mm shows {value}, expected {expected}"
                );
                checked += 1;
            }
        }
        assert_eq!(
            checked,
            grid.width_px as usize * grid.height_px as usize - coverage.unseen_px
        );
    }

    #[test]
    fn the_plane_induces_the_pairs_shift() {
        let pair = pair();
        let h = plane_homography(
            (&pair.reference.intrinsics, &pair.reference_pose),
            (&pair.other.intrinsics, &pair.other_pose),
            0.0,
        )
        .unwrap();
        assert!((h - pair.h_reference_from_other).amax() < 1e-9, "{h}");
    }

    #[test]
    fn the_blend_weights_fall_off_towards_each_border() {
        let pair = pair();
        let table = StitchTable::build(
            &grid(),
            StitchCamera {
                model: &pair.reference,
                pose: &pair.reference_pose,
            },
            &pair.other,
            &pair.h_reference_from_other,
        )
        .unwrap();
        // Along the middle row, the reference's weight only decreases as x grows into the other view.
        let row = grid().height_px / 2;
        let weights: Vec<u16> = (0..grid().width_px)
            .filter_map(
                |column| match table.sources[(row * grid().width_px + column) as usize] {
                    Source::Blend {
                        weight_reference, ..
                    } => Some(weight_reference),
                    _ => None,
                },
            )
            .collect();
        assert!(weights.len() > 20);
        assert!(weights.windows(2).all(|w| w[1] <= w[0]), "{weights:?}");
        assert!(weights.first().copied().unwrap_or(0) > 200);
        assert!(weights.last().copied().unwrap_or(256) < 56);
    }

    #[test]
    fn rgb_channels_are_stitched_alike() {
        let pair = pair();
        let table = StitchTable::build(
            &grid(),
            StitchCamera {
                model: &pair.reference,
                pose: &pair.reference_pose,
            },
            &pair.other,
            &pair.h_reference_from_other,
        )
        .unwrap();
        let gray_reference = frame_of_yard_x(&pair.reference, &pair.reference_pose);
        let gray_other = frame_of_yard_x(&pair.other, &pair.other_pose);
        let rgb =
            |gray: &[u8]| -> Vec<u8> { gray.iter().flat_map(|&g| [g, 255 - g, g / 2]).collect() };
        let gray = table.stitch_gray8(&gray_reference, &gray_other).unwrap();
        let color = table
            .stitch_rgb8(&rgb(&gray_reference), &rgb(&gray_other))
            .unwrap();
        for (g, c) in gray.iter().zip(color.chunks_exact(3)) {
            assert_eq!(c[0], *g);
            if *g != UNSEEN_GRAY {
                assert!((i32::from(c[1]) - (255 - i32::from(*g))).abs() <= 1);
            }
        }
    }

    #[test]
    fn bad_grids_homographies_and_frames_are_errors() {
        let pair = pair();
        let reference = StitchCamera {
            model: &pair.reference,
            pose: &pair.reference_pose,
        };
        let mut bad = grid();
        bad.mm_per_px = 0.0;
        assert!(matches!(
            StitchTable::build(&bad, reference, &pair.other, &pair.h_reference_from_other),
            Err(StitchError::BadGrid { .. })
        ));
        assert_eq!(
            StitchTable::build(&grid(), reference, &pair.other, &Matrix3::zeros()),
            Err(StitchError::SingularHomography)
        );
        let table = StitchTable::build(
            &grid(),
            reference,
            &pair.other,
            &pair.h_reference_from_other,
        )
        .unwrap();
        let frame = vec![0_u8; 320 * 240];
        assert!(matches!(
            table.stitch_gray8(&frame[1..], &frame),
            Err(StitchError::FrameSizeMismatch {
                camera: 0,
                actual_len: 76_799,
                ..
            })
        ));
        let mut short = vec![0_u8; 3];
        assert!(matches!(
            table.stitch_gray8_into(&frame, &frame, &mut short),
            Err(StitchError::FrameSizeMismatch { camera: 2, .. })
        ));
    }

    #[test]
    fn rays_beyond_the_lens_field_are_not_imaged() {
        // A strong barrel lens folds back beyond its field: far plate points must stay unseen, not
        // land inside the image.
        let model = camera(320, 240, -0.45);
        let pose = Pose::from_yaw_pitch_roll_deg([0.0, 0.0, 1000.0], 0.0, 0.0, 0.0);
        let grid = PanoramaGrid::covering([-6000.0, -6000.0], [6000.0, 6000.0], 50.0, 0.0);
        let table = StitchTable::build(
            &grid,
            StitchCamera {
                model: &model,
                pose: &pose,
            },
            &model,
            &Matrix3::identity(),
        )
        .unwrap();
        let limit = field_radius_limit(&model, 0).unwrap();
        for row in 0..grid.height_px {
            for column in 0..grid.width_px {
                let [x, y, _] = grid.yard_of_pixel(f64::from(column), f64::from(row));
                let radius = x.hypot(y) / 1000.0;
                let seen = !matches!(
                    table.sources[(row * grid.width_px + column) as usize],
                    Source::Unseen
                );
                if radius > limit {
                    assert!(
                        !seen,
                        "({x}, {y}) at radius {radius} beyond {limit} is imaged"
                    );
                }
            }
        }
        assert!(table.coverage().unseen_px > table.coverage().blended_px);
    }
}
