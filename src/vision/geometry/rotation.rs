//! Rotations and rigid transforms (pure): the nearest rotation to a 3×3 matrix, and the
//! conversions between nalgebra's two isometries (`Isometry3`, rotation as a unit quaternion, which
//! the solvers compose; `IsometryMatrix3`, rotation as a matrix, which the files hold) and from a
//! rotation matrix with a translation.

use nalgebra::{
    Isometry3, IsometryMatrix3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

/// Upper bound on the implicit-shift iterations of the SVD.
const SVD_MAX_ITERATIONS: usize = 1000;

/// The nearest rotation (Frobenius) to a 3×3 matrix, via its SVD: `U·Vᵀ`, with the last singular
/// direction flipped when that has a negative determinant. `None` for a non-finite matrix or an SVD
/// that does not converge.
#[must_use]
pub fn nearest_rotation(matrix: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !matrix.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = nalgebra::SVD::try_new(*matrix, true, true, f64::EPSILON, SVD_MAX_ITERATIONS)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut rotation = u * v_t;
    if rotation.determinant() < 0.0 {
        let flip = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        rotation = u * flip * v_t;
    }
    Some(rotation)
}

/// The isometry `p ↦ rotation·p + translation`; `rotation` is taken as a rotation unchecked.
#[must_use]
pub fn isometry_from_parts(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation)),
    )
}

/// The same transform with its rotation as a unit quaternion.
#[must_use]
pub fn isometry_of_matrix(m: &IsometryMatrix3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        m.translation,
        UnitQuaternion::from_rotation_matrix(&m.rotation),
    )
}

/// The same transform with its rotation as a matrix.
#[must_use]
pub fn isometry_matrix(isometry: &Isometry3<f64>) -> IsometryMatrix3<f64> {
    IsometryMatrix3::from_parts(isometry.translation, isometry.rotation.to_rotation_matrix())
}
