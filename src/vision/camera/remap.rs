//! Undistortion and other resampling through a table computed once: for every target pixel the
//! source pixel to sample ([`RemapTable`], made by [`super::CameraModel::undistortion_map`]), and
//! the bilinear resampling of an 8-bit grey image through it ([`remap_gray8`]).

/// Grey value of samples that fall outside the source image in [`remap_gray8`].
const OUT_OF_IMAGE_GRAY: u8 = 0;

/// Errors of [`remap_gray8`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RemapError {
    /// The source buffer does not hold `width_px × height_px` bytes.
    #[error(
        "source image holds {actual_len} bytes, but {width_px}×{height_px} needs {expected_len}"
    )]
    SourceSizeMismatch {
        width_px: u32,
        height_px: u32,
        expected_len: usize,
        actual_len: usize,
    },
}

/// For every pixel of a target image (row-major), the source pixel to sample.
#[derive(Debug, Clone, PartialEq)]
pub struct RemapTable {
    pub width_px: u32,
    pub height_px: u32,
    /// `source_px[row · width_px + column]` is `[u, v]` in the source image; non-finite entries mean
    /// "no source".
    pub source_px: Vec<[f32; 2]>,
}

impl RemapTable {
    /// Source pixel of the target pixel at `(column, row)`, `None` outside the table.
    #[must_use]
    pub fn source_px_at(&self, column: u32, row: u32) -> Option<[f32; 2]> {
        if column >= self.width_px || row >= self.height_px {
            return None;
        }
        self.source_px
            .get(row as usize * self.width_px as usize + column as usize)
            .copied()
    }
}

/// Resamples an 8-bit grey image (row-major, `width_px × height_px` bytes) through `table`,
/// bilinearly. Neighbours outside the source count as `OUT_OF_IMAGE_GRAY` (0) (OpenCV's
/// `BORDER_CONSTANT` with 0), as do non-finite table entries.
///
/// # Errors
///
/// [`RemapError::SourceSizeMismatch`] when `source` does not hold `width_px × height_px` bytes.
pub fn remap_gray8(
    source: &[u8],
    width_px: u32,
    height_px: u32,
    table: &RemapTable,
) -> Result<Vec<u8>, RemapError> {
    let width = width_px as usize;
    let height = height_px as usize;
    let expected_len = width * height;
    if source.len() != expected_len {
        return Err(RemapError::SourceSizeMismatch {
            width_px,
            height_px,
            expected_len,
            actual_len: source.len(),
        });
    }
    let gray_at = |column: i64, row: i64| -> f32 {
        if column < 0 || row < 0 {
            return f32::from(OUT_OF_IMAGE_GRAY);
        }
        let (column, row) = (column as usize, row as usize);
        if column >= width || row >= height {
            return f32::from(OUT_OF_IMAGE_GRAY);
        }
        source
            .get(row * width + column)
            .map_or(f32::from(OUT_OF_IMAGE_GRAY), |&gray| f32::from(gray))
    };
    let sample = |[u, v]: [f32; 2]| -> u8 {
        if !(u.is_finite() && v.is_finite()) {
            return OUT_OF_IMAGE_GRAY;
        }
        // Beyond one pixel outside the image every neighbour is outside: skip the casts.
        if u <= -1.0 || v <= -1.0 || u >= width_px as f32 || v >= height_px as f32 {
            return OUT_OF_IMAGE_GRAY;
        }
        let (u_floor, v_floor) = (u.floor(), v.floor());
        let (u_weight, v_weight) = (u - u_floor, v - v_floor);
        let (column, row) = (u_floor as i64, v_floor as i64);
        let top = gray_at(column, row) * (1.0 - u_weight) + gray_at(column + 1, row) * u_weight;
        let bottom =
            gray_at(column, row + 1) * (1.0 - u_weight) + gray_at(column + 1, row + 1) * u_weight;
        let gray = top * (1.0 - v_weight) + bottom * v_weight;
        gray.round().clamp(0.0, f32::from(u8::MAX)) as u8
    };
    Ok(table
        .source_px
        .iter()
        .map(|&source| sample(source))
        .collect())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn remap_gray8_samples_bilinearly_with_zero_outside() {
        // 2×2 source: 0 10 / 20 30.
        let source = [0, 10, 20, 30];
        let table = RemapTable {
            width_px: 5,
            height_px: 1,
            source_px: vec![
                [0.0, 0.0],
                [0.5, 0.5],  // (0 + 10 + 20 + 30) / 4 = 15
                [1.0, 0.25], // 10·0.75 + 30·0.25 = 15
                [1.5, 1.0],  // 30·0.5 + 0·0.5 (outside) = 15
                [f32::NAN, 0.0],
            ],
        };
        let remapped = remap_gray8(&source, 2, 2, &table).unwrap();
        assert_eq!(remapped, vec![0, 15, 15, 15, 0]);
        let far_outside = RemapTable {
            width_px: 2,
            height_px: 1,
            source_px: vec![[-3.0, 0.0], [0.0, 7.0]],
        };
        assert_eq!(
            remap_gray8(&source, 2, 2, &far_outside).unwrap(),
            vec![0, 0]
        );
    }

    #[test]
    fn remap_gray8_rejects_a_source_of_the_wrong_size() {
        let table = RemapTable {
            width_px: 0,
            height_px: 0,
            source_px: Vec::new(),
        };
        assert_eq!(
            remap_gray8(&[0; 5], 2, 2, &table),
            Err(RemapError::SourceSizeMismatch {
                width_px: 2,
                height_px: 2,
                expected_len: 4,
                actual_len: 5,
            })
        );
    }
}
