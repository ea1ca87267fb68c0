//! Files the user names, read within bounds and written whole: every reader of an outside file
//! refuses a folder, a device or a pipe before it reads a byte and stops at its kind's limit; every
//! writer of a result writes a temporary file beside the target and renames it into place, so a
//! reader never sees half a file and a failed write leaves the old one as it was.

use std::io::{ErrorKind, Read as _, Write as _};
use std::path::{Path, PathBuf};

/// The largest text file a run reads (a scenario, a plan, a world, lab.toml, a registration or a
/// calibration file): 16 MiB, far beyond any real one.
pub const MAX_TEXT_FILE_BYTES: u64 = 16 << 20;

/// The largest still-image file read (a chessboard view, a frame pair, a folder's frame): 256 MiB,
/// ten times an uncompressed 4K colour frame.
pub const MAX_IMAGE_FILE_BYTES: u64 = 256 << 20;

/// The largest room scan read (`replay --scan`): 256 MiB.
pub const MAX_SCAN_FILE_BYTES: u64 = 256 << 20;

/// A file's time this far in the future (copied from a machine whose clock is ahead) counts as
/// just now; further, it is refused.
const FUTURE_SKEW: std::time::Duration = std::time::Duration::from_secs(3600);

/// How long ago the file at `path` last changed, on the host's wall clock; why not, if its time
/// cannot be had (no such file, a file system without times, a time over an hour in the future).
pub fn age_of_file(path: &Path) -> Result<std::time::Duration, String> {
    let modified = std::fs::metadata(path)
        .and_then(|m| m.modified())
        .map_err(|e| e.to_string())?;
    #[allow(
        clippy::disallowed_methods,
        reason = "a file's age is on the wall clock its time is on; nothing pure reads it"
    )]
    let now = std::time::SystemTime::now();
    match now.duration_since(modified) {
        Ok(age) => Ok(age),
        Err(ahead) if ahead.duration() <= FUTURE_SKEW => Ok(std::time::Duration::ZERO),
        Err(ahead) => Err(format!(
            "changed {:.0} h in the future by this host's clock",
            ahead.duration().as_secs_f64() / 3600.0
        )),
    }
}

/// Why a file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("cannot read {}: {source}", .path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read {}: not a regular file ({kind})", .path.display())]
    NotRegular { path: PathBuf, kind: &'static str },
    #[error("cannot read {}: larger than the {} MiB such a file may have", .path.display(), .limit >> 20)]
    TooLarge { path: PathBuf, limit: u64 },
    #[error("cannot read {}: not UTF-8 text", .path.display())]
    NotText { path: PathBuf },
    #[error("{} exists; --force replaces it", .path.display())]
    Exists { path: PathBuf },
    #[error("cannot write {}: it is a folder", .path.display())]
    WriteFolder { path: PathBuf },
    #[error("cannot write {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

impl FileError {
    /// Whether the fault is the input's (a file named wrongly, unreadable, too large, not text, or
    /// one that would be overwritten), not the world's (a disk that fails a write).
    pub fn is_input(&self) -> bool {
        !matches!(self, FileError::Write { .. })
    }
}

/// The text of the file at `path`: a regular file of at most [`MAX_TEXT_FILE_BYTES`] in UTF-8.
/// A device, a folder or a pipe (`/dev/zero`, say) is refused before it is read, and a file that
/// grows past the limit while it is read is refused at the limit.
pub fn read_text(path: &Path) -> Result<String, FileError> {
    let bytes = read_bytes(path, MAX_TEXT_FILE_BYTES)?;
    String::from_utf8(bytes).map_err(|_| FileError::NotText {
        path: path.to_owned(),
    })
}

/// The bytes of the regular file at `path`, at most `limit` of them (see [`read_text`]).
pub fn read_bytes(path: &Path, limit: u64) -> Result<Vec<u8>, FileError> {
    let file = open_regular(path, limit)?;
    let mut bytes = Vec::new();
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|source| FileError::Read {
            path: path.to_owned(),
            source,
        })?;
    if bytes.len() as u64 > limit {
        return Err(FileError::TooLarge {
            path: path.to_owned(),
            limit,
        });
    }
    Ok(bytes)
}

/// The regular file at `path` opened for reading, refused when it is a folder, a device or a pipe,
/// or larger than `limit` bytes (`u64::MAX` for a file read as a stream, such as a recording).
pub fn open_regular(path: &Path, limit: u64) -> Result<std::fs::File, FileError> {
    let read_error = |source| FileError::Read {
        path: path.to_owned(),
        source,
    };
    let metadata = std::fs::metadata(path).map_err(read_error)?;
    if !metadata.is_file() {
        return Err(FileError::NotRegular {
            path: path.to_owned(),
            kind: kind_of(&metadata.file_type()),
        });
    }
    if metadata.len() > limit {
        return Err(FileError::TooLarge {
            path: path.to_owned(),
            limit,
        });
    }
    std::fs::File::open(path).map_err(read_error)
}

/// What a file that is not a regular one is, in words.
fn kind_of(file_type: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt as _;
    if file_type.is_dir() {
        "a folder"
    } else if file_type.is_char_device() || file_type.is_block_device() {
        "a device"
    } else if file_type.is_fifo() {
        "a pipe"
    } else if file_type.is_socket() {
        "a socket"
    } else {
        "neither a file nor a folder"
    }
}

/// Whether a write may replace a file that is already there.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Overwrite {
    /// An existing file is an error ([`FileError::Exists`]); the default of every command.
    Refuse,
    /// An existing file is replaced (`--force`).
    Replace,
}

impl Overwrite {
    /// [`Overwrite::Replace`] when `force`.
    pub fn when(force: bool) -> Self {
        if force {
            Overwrite::Replace
        } else {
            Overwrite::Refuse
        }
    }
}

/// Writes `bytes` to `path` whole: into a temporary file beside it, flushed to the disk, then
/// renamed into place (with [`Overwrite::Refuse`] linked into place, which fails if a file
/// appeared meanwhile). A write that fails leaves whatever was at `path` untouched. The folder is
/// made when missing.
pub fn write_atomic(path: &Path, bytes: &[u8], overwrite: Overwrite) -> Result<(), FileError> {
    let write_error = |source| FileError::Write {
        path: path.to_owned(),
        source,
    };
    if path.is_dir() {
        return Err(FileError::WriteFolder {
            path: path.to_owned(),
        });
    }
    if overwrite == Overwrite::Refuse && path.symlink_metadata().is_ok() {
        return Err(FileError::Exists {
            path: path.to_owned(),
        });
    }
    let folder = match path.parent() {
        Some(folder) if !folder.as_os_str().is_empty() => folder.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&folder).map_err(write_error)?;
    let name = path.file_name().map_or_else(
        || "output".into(),
        |name| name.to_string_lossy().into_owned(),
    );
    let temporary = folder.join(format!(".{name}.{}.partial", std::process::id()));
    let written = std::fs::File::create(&temporary).and_then(|mut file| {
        file.write_all(bytes)?;
        file.sync_all()
    });
    let placed = written.and_then(|()| match overwrite {
        Overwrite::Replace => std::fs::rename(&temporary, path),
        Overwrite::Refuse => {
            std::fs::hard_link(&temporary, path).and_then(|()| std::fs::remove_file(&temporary))
        }
    });
    placed.map_err(|source| {
        let _ = std::fs::remove_file(&temporary);
        if source.kind() == ErrorKind::AlreadyExists {
            FileError::Exists {
                path: path.to_owned(),
            }
        } else {
            write_error(source)
        }
    })
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("yardmaster-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn refusal(path: &Path) -> String {
        read_text(path).unwrap_err().to_string()
    }

    #[test]
    fn a_files_age_is_from_its_last_change_and_a_little_future_is_now() {
        let dir = scratch("age");
        let path = dir.join("calibration.toml");
        std::fs::write(&path, "").unwrap();
        let file = std::fs::File::options().write(true).open(&path).unwrap();
        #[allow(
            clippy::disallowed_methods,
            reason = "the test sets a file's time on the wall clock it is read against"
        )]
        let now = std::time::SystemTime::now();
        let day = std::time::Duration::from_secs(86_400);
        file.set_modified(now - 3 * day).unwrap();
        let age = age_of_file(&path).unwrap();
        assert!(age >= 3 * day && age < 3 * day + day / 24, "{age:?}");
        // Copied from a machine whose clock is ten minutes ahead: just now.
        file.set_modified(now + std::time::Duration::from_secs(600))
            .unwrap();
        assert_eq!(age_of_file(&path).unwrap(), std::time::Duration::ZERO);
        // Two hours ahead: refused, and said.
        file.set_modified(now + std::time::Duration::from_secs(7200))
            .unwrap();
        assert!(age_of_file(&path).unwrap_err().contains("in the future"));
        assert!(age_of_file(&dir.join("missing.toml")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_device_a_folder_an_oversized_or_binary_file_is_refused_before_it_is_read() {
        assert_eq!(
            refusal(Path::new("/dev/zero")),
            "cannot read /dev/zero: not a regular file (a device)"
        );
        assert_eq!(
            refusal(Path::new(".")),
            "cannot read .: not a regular file (a folder)"
        );
        let dir = scratch("read");
        let large = dir.join("large.toml");
        // Sparse: the size is what counts, nothing is written.
        std::fs::File::create(&large)
            .unwrap()
            .set_len(MAX_TEXT_FILE_BYTES + 1)
            .unwrap();
        assert!(refusal(&large).contains("larger than the 16 MiB"));
        let binary = dir.join("binary.toml");
        std::fs::write(&binary, [0xff, 0xfe, 0x00, 0x80]).unwrap();
        assert!(refusal(&binary).contains("not UTF-8 text"));
        let empty = dir.join("empty.toml");
        std::fs::write(&empty, b"").unwrap();
        assert_eq!(read_text(&empty).unwrap(), "");
        assert!(refusal(&dir.join("missing.toml")).contains("cannot read"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_atomic_write_refuses_an_existing_file_unless_told_and_leaves_no_partial_file() {
        let dir = scratch("write");
        let path = dir.join("nested/result.toml");
        write_atomic(&path, b"first", Overwrite::Refuse).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        let refused = write_atomic(&path, b"second", Overwrite::Refuse).unwrap_err();
        assert!(matches!(refused, FileError::Exists { .. }), "{refused}");
        assert!(refused.to_string().contains("--force"));
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        write_atomic(&path, b"second", Overwrite::Replace).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let folder = write_atomic(&dir, b"x", Overwrite::Replace).unwrap_err();
        assert!(matches!(folder, FileError::WriteFolder { .. }), "{folder}");
        let left: Vec<_> = std::fs::read_dir(dir.join("nested"))
            .unwrap()
            .map(|entry| entry.unwrap().file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from("result.toml")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
