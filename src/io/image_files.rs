//! Still-image files (a chessboard view, a frame of a pair): read within
//! [`files::MAX_IMAGE_FILE_BYTES`] by [`files::read_bytes`] (a folder, a device or a pipe refused
//! before it is read) and decoded by [`crate::vision::image_file`], which recognises the format by
//! the bytes, bounds the decoded size and refuses damaged data.

use std::path::{Path, PathBuf};

use image::{DynamicImage, GrayImage};

use crate::io::files::{self, FileError};
use crate::vision::image_file::{self, ImageFileError};

/// Why an image file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ImageReadError {
    #[error(transparent)]
    File(#[from] FileError),
    #[error("cannot read the image {}: {source}", .path.display())]
    Image {
        path: PathBuf,
        source: ImageFileError,
    },
}

/// The image at `path`, as decoded (see [`image_file::decode_image`]).
pub fn read_image(path: &Path) -> Result<DynamicImage, ImageReadError> {
    let bytes = files::read_bytes(path, files::MAX_IMAGE_FILE_BYTES)?;
    image_file::decode_image(&bytes).map_err(|source| ImageReadError::Image {
        path: path.to_owned(),
        source,
    })
}

/// The image at `path` as 8-bit grey (see [`image_file::decode_gray`]).
pub fn read_gray_image(path: &Path) -> Result<GrayImage, ImageReadError> {
    let bytes = files::read_bytes(path, files::MAX_IMAGE_FILE_BYTES)?;
    image_file::decode_gray(&bytes).map_err(|source| ImageReadError::Image {
        path: path.to_owned(),
        source,
    })
}
