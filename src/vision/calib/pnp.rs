//! The pose of a calibrated camera from known points (PnP, [`solve_pnp`]), and a ceiling camera's
//! pose over the plate from a board lying on it or from marked points
//! ([`plate_pose_from_board`], [`plate_pose_from_points`]).
//!
//! The pixels are undistorted; the start is a homography decomposition (coplanar points) or a DLT
//! (general points); the pose is then refined by Levenberg–Marquardt on the reprojection error.

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Matrix4, SMatrix, Vector3};

use crate::vision::calib::refine::{
    PoseProblem, ViewsProblem, camera_parameters, pose_array, pose_isometry, pose_parameters,
};
use crate::vision::calib::zhang::{homography_dlt, null_vector, pose_from_homography};
use crate::vision::calib::{
    Board, COLLINEAR_RATIO_MAX, COPLANAR_RATIO_MAX, CalibrationError, CalibrationOptions,
    ImageSize, MIN_COPLANAR_POINTS, MIN_NON_PLANAR_POINTS, SVD_MAX_ITERATIONS, check_in_front,
    rms_of,
};
use crate::vision::camera::{CameraModel, DistortionModel, Pose};
use crate::vision::geometry::lm::{self, LmOptions};
use crate::vision::geometry::rotation::{isometry_from_parts, nearest_rotation};

/// The result of [`solve_pnp`].
#[derive(Debug, Clone, PartialEq)]
pub struct PnpSolution {
    /// Maps object points (mm) to camera points (mm).
    pub camera_from_object: Isometry3<f64>,
    /// RMS reprojection error.
    pub rms_px: f64,
    /// Reprojection error of each point, projected minus measured.
    pub residuals_px: Vec<[f64; 2]>,
}

/// Where a ceiling camera is over the plate, from [`plate_pose_from_board`] or
/// [`plate_pose_from_points`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlatePoseSolution {
    /// The camera's pose in the yard.
    pub pose: Pose,
    /// RMS reprojection error.
    pub rms_px: f64,
    /// Reprojection error of each point, projected minus measured.
    pub residuals_px: Vec<[f64; 2]>,
}

/// The pose of a calibrated camera from object points and their pixels: undistortion, then a
/// homography decomposition (coplanar points, at least [`MIN_COPLANAR_POINTS`]) or a DLT (general
/// points, at least [`MIN_NON_PLANAR_POINTS`]), refined by Levenberg–Marquardt on the reprojection
/// error with [`CalibrationOptions::default`]'s pose settings.
///
/// # Errors
///
/// [`CalibrationError::LengthMismatch`], [`CalibrationError::NonFinitePoint`],
/// [`CalibrationError::TooFewPoints`], [`CalibrationError::DegeneratePoints`] (collinear or
/// coincident points), [`CalibrationError::Undistort`], [`CalibrationError::PointBehindCamera`],
/// [`CalibrationError::Refinement`].
pub fn solve_pnp(
    camera: &CameraModel,
    object_points_mm: &[[f64; 3]],
    image_points_px: &[[f64; 2]],
) -> Result<PnpSolution, CalibrationError> {
    solve_pnp_with(
        camera,
        object_points_mm,
        image_points_px,
        &CalibrationOptions::default().pose,
    )
}

/// The camera's pose in the yard from a board lying on the plate at a known place.
///
/// # Errors
///
/// [`CalibrationError::InvalidBoard`], and those of [`solve_pnp`] (a corner list of the wrong
/// length is [`CalibrationError::LengthMismatch`]).
pub fn plate_pose_from_board(
    camera: &CameraModel,
    board: &Board,
    corners_px: &[[f64; 2]],
    yard_from_board: Isometry3<f64>,
) -> Result<PlatePoseSolution, CalibrationError> {
    board.validate()?;
    let solution = solve_pnp(camera, &board.object_points_mm(), corners_px)?;
    Ok(PlatePoseSolution {
        pose: Pose {
            yard_from_camera: yard_from_board * solution.camera_from_object.inverse(),
        },
        rms_px: solution.rms_px,
        residuals_px: solution.residuals_px,
    })
}

/// The camera's pose in the yard from marked yard points (at least [`MIN_COPLANAR_POINTS`] when
/// they are coplanar, [`MIN_NON_PLANAR_POINTS`] otherwise) and their pixels.
///
/// # Errors
///
/// Those of [`solve_pnp`].
pub fn plate_pose_from_points(
    camera: &CameraModel,
    yard_points_mm: &[[f64; 3]],
    pixels_px: &[[f64; 2]],
) -> Result<PlatePoseSolution, CalibrationError> {
    let solution = solve_pnp(camera, yard_points_mm, pixels_px)?;
    Ok(PlatePoseSolution {
        pose: Pose {
            yard_from_camera: solution.camera_from_object.inverse(),
        },
        rms_px: solution.rms_px,
        residuals_px: solution.residuals_px,
    })
}

pub(super) fn solve_pnp_with(
    camera: &CameraModel,
    object_points_mm: &[[f64; 3]],
    image_points_px: &[[f64; 2]],
    options: &LmOptions,
) -> Result<PnpSolution, CalibrationError> {
    if object_points_mm.len() != image_points_px.len() {
        return Err(CalibrationError::LengthMismatch {
            object_points: object_points_mm.len(),
            image_points: image_points_px.len(),
        });
    }
    let finite = |values: &[f64]| values.iter().all(|v| v.is_finite());
    if let Some(index) = object_points_mm
        .iter()
        .zip(image_points_px)
        .position(|(object, pixel)| !(finite(object) && finite(pixel)))
    {
        return Err(CalibrationError::NonFinitePoint { index });
    }
    if object_points_mm.len() < MIN_COPLANAR_POINTS {
        return Err(CalibrationError::TooFewPoints {
            points: object_points_mm.len(),
            minimum: MIN_COPLANAR_POINTS,
        });
    }
    let shape = PointSetShape::of(object_points_mm).ok_or(CalibrationError::DegeneratePoints {
        ratio: 0.0,
        threshold: COLLINEAR_RATIO_MAX,
    })?;
    let collinear_ratio = shape.spread[1] / shape.spread[0];
    if collinear_ratio.is_nan() || collinear_ratio < COLLINEAR_RATIO_MAX {
        return Err(CalibrationError::DegeneratePoints {
            ratio: collinear_ratio,
            threshold: COLLINEAR_RATIO_MAX,
        });
    }
    let coplanar = shape.spread[2] / shape.spread[0] < COPLANAR_RATIO_MAX;
    if !coplanar && object_points_mm.len() < MIN_NON_PLANAR_POINTS {
        return Err(CalibrationError::TooFewPoints {
            points: object_points_mm.len(),
            minimum: MIN_NON_PLANAR_POINTS,
        });
    }
    let normalised = image_points_px
        .iter()
        .enumerate()
        .map(|(index, pixel)| {
            camera
                .undistort(camera.normalised_from_pixel(*pixel))
                .map_err(|source| CalibrationError::Undistort { index, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let degenerate = CalibrationError::DegeneratePoints {
        ratio: collinear_ratio,
        threshold: COLLINEAR_RATIO_MAX,
    };
    let initial = if coplanar {
        coplanar_pose(&shape, object_points_mm, &normalised)
    } else {
        dlt_pose(object_points_mm, &normalised)
    }
    .ok_or(degenerate)?;
    check_in_front(&initial, object_points_mm)?;

    let (model, _) = DistortionModel::of(&camera.distortion);
    let problem = ViewsProblem {
        model,
        coefficient_count: model.coefficient_count(),
        image_size: ImageSize {
            width_px: camera.intrinsics.width_px,
            height_px: camera.intrinsics.height_px,
        },
        object_points_mm,
        views: vec![image_points_px],
    };
    let global = camera_parameters(camera);
    let pose_problem = PoseProblem {
        problem: &problem,
        global: &global,
        block: 0,
    };
    let solution = lm::minimise(
        &pose_problem,
        DVector::from_column_slice(&pose_parameters(&initial)),
        options,
    )?;
    let camera_from_object = pose_isometry(&pose_array(solution.parameters.as_slice()));
    check_in_front(&camera_from_object, object_points_mm)?;
    let residuals_px: Vec<[f64; 2]> = solution
        .residuals
        .as_slice()
        .chunks_exact(2)
        .map(|r| [r[0], r[1]])
        .collect();
    Ok(PnpSolution {
        camera_from_object,
        rms_px: rms_of(solution.residuals.norm_squared(), residuals_px.len()),
        residuals_px,
    })
}

/// Centroid and principal axes of a point set.
pub(super) struct PointSetShape {
    pub(super) centroid: Vector3<f64>,
    /// Principal axes as columns, the first the longest; a right-handed frame.
    pub(super) axes: Matrix3<f64>,
    /// Singular values of the centred points, descending.
    pub(super) spread: [f64; 3],
}

impl PointSetShape {
    /// `None` when the points coincide or the SVD fails.
    pub(super) fn of(points: &[[f64; 3]]) -> Option<Self> {
        let count = points.len() as f64;
        let centroid = points
            .iter()
            .fold(Vector3::zeros(), |sum, p| sum + Vector3::from(*p))
            / count;
        let mut scatter = Matrix3::zeros();
        for p in points {
            let d = Vector3::from(*p) - centroid;
            scatter += d * d.transpose();
        }
        let svd = nalgebra::SVD::try_new(scatter, true, false, f64::EPSILON, SVD_MAX_ITERATIONS)?;
        let u = svd.u?;
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        let spread = order.map(|i| svd.singular_values[i].max(0.0).sqrt());
        if !(spread[0] > 0.0 && spread[0].is_finite()) {
            return None;
        }
        let first = u.column(order[0]).into_owned();
        let second = u.column(order[1]).into_owned();
        let axes = Matrix3::from_columns(&[first, second, first.cross(&second)]);
        Some(Self {
            centroid,
            axes,
            spread,
        })
    }
}

/// PnP initialisation for coplanar points: a homography from plane coordinates to undistorted
/// normalised coordinates, decomposed.
pub(super) fn coplanar_pose(
    shape: &PointSetShape,
    object_points_mm: &[[f64; 3]],
    normalised: &[[f64; 2]],
) -> Option<Isometry3<f64>> {
    let object_from_plane = isometry_from_parts(&shape.axes, shape.centroid);
    let plane_from_object = object_from_plane.inverse();
    let plane_mm: Vec<[f64; 2]> = object_points_mm
        .iter()
        .map(|p| {
            let q = plane_from_object * nalgebra::Point3::from(*p);
            [q.x, q.y]
        })
        .collect();
    let homography = homography_dlt(&plane_mm, normalised)?;
    let camera_from_plane = pose_from_homography(&Matrix3::identity(), &homography)?;
    Some(camera_from_plane * plane_from_object)
}

/// PnP initialisation for general points: the DLT of `[R | t]` from normalised coordinates.
pub(super) fn dlt_pose(
    object_points_mm: &[[f64; 3]],
    normalised: &[[f64; 2]],
) -> Option<Isometry3<f64>> {
    let count = object_points_mm.len() as f64;
    let centroid = object_points_mm
        .iter()
        .fold(Vector3::zeros(), |sum, p| sum + Vector3::from(*p))
        / count;
    let mean_distance = object_points_mm
        .iter()
        .map(|p| (Vector3::from(*p) - centroid).norm())
        .sum::<f64>()
        / count;
    if mean_distance.is_nan() || mean_distance <= 0.0 {
        return None;
    }
    let object_scale = 3.0_f64.sqrt() / mean_distance;
    let mut object_normalisation = Matrix4::identity() * object_scale;
    object_normalisation[(3, 3)] = 1.0;
    for axis in 0..3 {
        object_normalisation[(axis, 3)] = -object_scale * centroid[axis];
    }
    let image_normalisation = hartley_normalisation(normalised)?;
    let mut system = DMatrix::zeros(2 * object_points_mm.len(), 12);
    for (i, (object, image)) in object_points_mm.iter().zip(normalised).enumerate() {
        let o = Vector3::from(*object);
        let o = (o - centroid) * object_scale;
        let [u, v] = apply_homography(&image_normalisation, *image);
        let homogeneous = [o.x, o.y, o.z, 1.0];
        for k in 0..4 {
            system[(2 * i, k)] = homogeneous[k];
            system[(2 * i, 8 + k)] = -u * homogeneous[k];
            system[(2 * i + 1, 4 + k)] = homogeneous[k];
            system[(2 * i + 1, 8 + k)] = -v * homogeneous[k];
        }
    }
    let (p, _) = null_vector(system)?;
    let normalised_projection = SMatrix::<f64, 3, 4>::from_row_slice(p.as_slice());
    let projection =
        image_normalisation.try_inverse()? * normalised_projection * object_normalisation;
    let mut left = projection.fixed_view::<3, 3>(0, 0).into_owned();
    let mut last = projection.column(3).into_owned();
    if left.determinant() < 0.0 {
        left = -left;
        last = -last;
    }
    let svd = nalgebra::SVD::try_new(left, false, false, f64::EPSILON, SVD_MAX_ITERATIONS)?;
    let scale = svd.singular_values.mean();
    let rotation = nearest_rotation(&left)?;
    (scale > 0.0 && scale.is_finite()).then(|| isometry_from_parts(&rotation, last / scale))
}

/// Hartley's normalisation: translate the centroid to the origin and scale the mean distance to
/// √2. `None` when the points coincide.
pub(super) fn hartley_normalisation(points: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let count = points.len() as f64;
    let centroid = points
        .iter()
        .fold([0.0, 0.0], |sum, p| [sum[0] + p[0], sum[1] + p[1]]);
    let centroid = [centroid[0] / count, centroid[1] / count];
    let mean_distance = points
        .iter()
        .map(|p| (p[0] - centroid[0]).hypot(p[1] - centroid[1]))
        .sum::<f64>()
        / count;
    if !(mean_distance > 0.0 && mean_distance.is_finite()) {
        return None;
    }
    let scale = std::f64::consts::SQRT_2 / mean_distance;
    Some(Matrix3::new(
        scale,
        0.0,
        -scale * centroid[0],
        0.0,
        scale,
        -scale * centroid[1],
        0.0,
        0.0,
        1.0,
    ))
}

pub(super) fn apply_homography(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    [q.x / q.z, q.y / q.z]
}
