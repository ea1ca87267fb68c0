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

/// A point's reprojection error beyond which the robust plate pose calls it an outlier, px: well
/// above the error of a hand-marked point (a pixel or two) or a detected corner (a tenth).
pub const PLATE_OUTLIER_THRESHOLD_PX: f64 = 5.0;

/// Most minimal subsets the robust plate pose tries; fewer point sets are tried whole.
const PLATE_RANSAC_MAX_SUBSETS: usize = 300;

/// Seed of the subsets drawn when there are more than [`PLATE_RANSAC_MAX_SUBSETS`].
const PLATE_RANSAC_SEED: u64 = 0x0070_6c61_7465;

/// A point left out of the robust plate pose.
#[derive(Debug, Clone, PartialEq)]
pub struct PlateOutlier {
    /// Its index in the points given.
    pub index: usize,
    /// Its reprojection error under the pose fitted to the inliers, px.
    pub error_px: f64,
}

/// The plate pose fitted robustly: [`PlatePoseSolution`] on the inliers, and the outliers.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustPlatePose {
    /// The pose refitted on the inliers; its RMS and residuals are the inliers'.
    pub solution: PlatePoseSolution,
    /// Indices of the points within [`PLATE_OUTLIER_THRESHOLD_PX`], ascending.
    pub inliers: Vec<usize>,
    /// The others, ascending by index.
    pub outliers: Vec<PlateOutlier>,
}

/// Reprojection error of each point under `camera_from_object` (infinite behind the camera).
fn reprojection_errors_px(
    camera: &CameraModel,
    camera_from_object: &Isometry3<f64>,
    object_points_mm: &[[f64; 3]],
    image_points_px: &[[f64; 2]],
) -> Vec<f64> {
    object_points_mm
        .iter()
        .zip(image_points_px)
        .map(|(&[x, y, z], pixel)| {
            let p = camera_from_object * nalgebra::Point3::new(x, y, z);
            camera
                .project([p.x, p.y, p.z])
                .map_or(f64::INFINITY, |[u, v]| (u - pixel[0]).hypot(v - pixel[1]))
        })
        .collect()
}

/// Every `k`-subset of `0..n` in lexicographic order when there are at most `max` of them, else
/// `max` subsets drawn with a seeded generator.
fn pose_subsets(n: usize, k: usize, max: usize) -> Vec<Vec<usize>> {
    use rand::{RngExt as _, SeedableRng as _};
    let mut count: u128 = 1;
    for i in 0..k {
        count = count * (n - i) as u128 / (i + 1) as u128;
    }
    if count <= max as u128 {
        let mut subsets = Vec::new();
        let mut subset: Vec<usize> = (0..k).collect();
        loop {
            subsets.push(subset.clone());
            let Some(i) = (0..k).rev().find(|&i| subset[i] < n - k + i) else {
                return subsets;
            };
            subset[i] += 1;
            for j in i + 1..k {
                subset[j] = subset[j - 1] + 1;
            }
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(PLATE_RANSAC_SEED);
    (0..max)
        .map(|_| {
            let mut subset: Vec<usize> = Vec::with_capacity(k);
            while subset.len() < k {
                let candidate = rng.random_range(0..n);
                if !subset.contains(&candidate) {
                    subset.push(candidate);
                }
            }
            subset.sort_unstable();
            subset
        })
        .collect()
}

/// PnP robust to outliers: the fit of all points when every point lies within
/// [`PLATE_OUTLIER_THRESHOLD_PX`]; otherwise RANSAC over minimal subsets (four points when
/// coplanar, six otherwise; every subset when there are at most 300, else 300 seeded ones), the
/// subset with most points within the threshold (then the smallest sum of their errors) winning,
/// refitted on those points and the inliers taken again under the refitted pose.
fn solve_pnp_robust(
    camera: &CameraModel,
    object_points_mm: &[[f64; 3]],
    image_points_px: &[[f64; 2]],
) -> Result<(PnpSolution, Vec<usize>, Vec<PlateOutlier>), CalibrationError> {
    let all = solve_pnp(camera, object_points_mm, image_points_px);
    let split = |solution: PnpSolution| {
        let errors = reprojection_errors_px(
            camera,
            &solution.camera_from_object,
            object_points_mm,
            image_points_px,
        );
        let inliers: Vec<usize> = (0..errors.len())
            .filter(|&i| errors[i] <= PLATE_OUTLIER_THRESHOLD_PX)
            .collect();
        let outliers = (0..errors.len())
            .filter(|&i| errors[i] > PLATE_OUTLIER_THRESHOLD_PX)
            .map(|index| PlateOutlier {
                index,
                error_px: errors[index],
            })
            .collect::<Vec<_>>();
        (solution, inliers, outliers)
    };
    let first_error = match all {
        Ok(solution) => {
            let (solution, inliers, outliers) = split(solution);
            if outliers.is_empty() {
                return Ok((solution, inliers, outliers));
            }
            None
        }
        Err(error) => Some(error),
    };
    let n = object_points_mm.len();
    let mut best: Option<(usize, f64, Vec<usize>)> = None;
    for k in [MIN_COPLANAR_POINTS, MIN_NON_PLANAR_POINTS] {
        if n < k {
            break;
        }
        for subset in pose_subsets(n, k, PLATE_RANSAC_MAX_SUBSETS) {
            let objects: Vec<[f64; 3]> = subset.iter().map(|&i| object_points_mm[i]).collect();
            let pixels: Vec<[f64; 2]> = subset.iter().map(|&i| image_points_px[i]).collect();
            let Ok(fit) = solve_pnp(camera, &objects, &pixels) else {
                continue;
            };
            let errors = reprojection_errors_px(
                camera,
                &fit.camera_from_object,
                object_points_mm,
                image_points_px,
            );
            let inliers: Vec<usize> = (0..n)
                .filter(|&i| errors[i] <= PLATE_OUTLIER_THRESHOLD_PX)
                .collect();
            let sum: f64 = inliers.iter().map(|&i| errors[i]).sum();
            let better = best.as_ref().is_none_or(|(count, best_sum, _)| {
                inliers.len() > *count || (inliers.len() == *count && sum < *best_sum)
            });
            if better {
                best = Some((inliers.len(), sum, inliers));
            }
        }
        if best.is_some() {
            break;
        }
    }
    let Some((_, _, inliers)) = best else {
        return Err(first_error.unwrap_or(CalibrationError::TooFewPoints {
            points: n,
            minimum: MIN_COPLANAR_POINTS,
        }));
    };
    let objects: Vec<[f64; 3]> = inliers.iter().map(|&i| object_points_mm[i]).collect();
    let pixels: Vec<[f64; 2]> = inliers.iter().map(|&i| image_points_px[i]).collect();
    let refit = solve_pnp(camera, &objects, &pixels)?;
    let (refit_all, inliers, outliers) = split(refit);
    // The reported fit is the one on the inliers as taken under the refitted pose.
    let objects: Vec<[f64; 3]> = inliers.iter().map(|&i| object_points_mm[i]).collect();
    let pixels: Vec<[f64; 2]> = inliers.iter().map(|&i| image_points_px[i]).collect();
    let solution = solve_pnp(camera, &objects, &pixels).unwrap_or(refit_all);
    Ok((solution, inliers, outliers))
}

/// [`plate_pose_from_points`] robust to outliers (see [`PLATE_OUTLIER_THRESHOLD_PX`]): a mark
/// measured or clicked wrongly is left out and listed instead of pulling the pose away.
///
/// # Errors
///
/// Those of [`solve_pnp`] on the points or on the inliers.
pub fn robust_plate_pose_from_points(
    camera: &CameraModel,
    yard_points_mm: &[[f64; 3]],
    pixels_px: &[[f64; 2]],
) -> Result<RobustPlatePose, CalibrationError> {
    let (solution, inliers, outliers) = solve_pnp_robust(camera, yard_points_mm, pixels_px)?;
    Ok(RobustPlatePose {
        solution: PlatePoseSolution {
            pose: Pose {
                yard_from_camera: solution.camera_from_object.inverse(),
            },
            rms_px: solution.rms_px,
            residuals_px: solution.residuals_px,
        },
        inliers,
        outliers,
    })
}

/// [`plate_pose_from_board`] robust to outliers among the corners.
///
/// # Errors
///
/// [`CalibrationError::InvalidBoard`], and those of [`solve_pnp`].
pub fn robust_plate_pose_from_board(
    camera: &CameraModel,
    board: &Board,
    corners_px: &[[f64; 2]],
    yard_from_board: Isometry3<f64>,
) -> Result<RobustPlatePose, CalibrationError> {
    board.validate()?;
    let (solution, inliers, outliers) =
        solve_pnp_robust(camera, &board.object_points_mm(), corners_px)?;
    Ok(RobustPlatePose {
        solution: PlatePoseSolution {
            pose: Pose {
                yard_from_camera: yard_from_board * solution.camera_from_object.inverse(),
            },
            rms_px: solution.rms_px,
            residuals_px: solution.residuals_px,
        },
        inliers,
        outliers,
    })
}
