//! The essential matrix between two calibrated views: Nistér's five-point minimal solver, the
//! Sampson distance, robust estimation with [`ransac`], refinement on the essential manifold with
//! [`lm::minimise`], and the decomposition into a relative pose with cheirality.
//!
//! # Frames and conventions
//!
//! - A [`Correspondence`] pairs a point `a` in image A with a point `b` in image B, here in
//!   **normalised** coordinates (undistorted and `K⁻¹`-applied, `x = X/Z` in each camera's frame,
//!   see `camera`).
//! - The essential matrix satisfies `x_bᵀ·E·x_a = 0` with `x = [x, y, 1]` and
//!   `E = [t]ₓ·R` for `X_b = R·X_a + t` (the pose `b_from_a`). Returned scaled to singular values
//!   `(1, 1, 0)`, i.e. for a unit baseline; its sign is arbitrary. Its residual is the **Sampson
//!   distance** `|x_bᵀ E x_a| / √((E x_a)₁² + (E x_a)₂² + (Eᵀ x_b)₁² + (Eᵀ x_b)₂²)`, the first-order
//!   distance of the correspondence (a point in 4-D) to the epipolar variety, in normalised units.
//!   The Sampson error is commonly quoted squared (MATLAB's fundamental-matrix thresholds are);
//!   here its root is compared with [`RansacOptions::threshold`] so that the threshold is linear:
//!   a threshold of `t_px` pixels is `t_px / f_px` in normalised units (divide by the focal
//!   length in pixels).
//!
//! # Solvers
//!
//!   solver MATLAB's `estimateEssentialMatrix` uses. The 4-D null space of the 5×9 epipolar design
//!   gives `E = x·X + y·Y + z·Z + W`; the ten cubic constraints `det E = 0` and
//!   `2·E·Eᵀ·E − tr(E·Eᵀ)·E = 0` are Gauss–Jordan-reduced over the ten cubic monomials, which
//!   expresses them in the basis `[x², xy, xz, y², yz, z², x, y, z, 1]` of the quotient ring; the
//!   10×10 action matrix of multiplication by `x` has the solutions' basis vectors as right
//!   eigenvectors. Each real eigenvalue is `x` of one root; its eigenvector's `y` and `z` follow
//!   from six linear equations (see `root_y_z`): up to ten candidates `E`.
//! - Refinement of `E` minimises the squared Sampson distances over the inliers, with `E`
//!   parameterised on the essential manifold as `U·diag(1, 1, 0)·Vᵀ`, `U` and `V` rotations
//!   updated by `exp([ω]ₓ)` (six parameters for five degrees of freedom; the damping absorbs the
//!   gauge direction).
//!
//! Pure: no IO, no clock, no threads; every decomposition is bounded; non-finite input is an error,
//! never a panic.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
    linalg::Schur,
};

use crate::vision::geometry::lm::{self, LeastSquares, LmOptions};
use crate::vision::geometry::ransac::{self, RansacModel, RansacOptions, RansacResult};
use crate::vision::geometry::two_view::{
    Correspondence, GeometryError, MATRIX3_ENTRIES, is_finite3, refine_on_inliers, right_singular,
    svd3, validate,
};

/// Correspondences in a minimal essential-matrix sample.
pub const ESSENTIAL_SAMPLE_SIZE: usize = 5;

/// Upper bound on the iterations of the Schur decomposition of the action matrix.
const SCHUR_MAX_ITERATIONS: usize = 1000;

/// Fifth over first singular value of the epipolar design matrix below which a five-point sample
/// is degenerate (repeated or dependent correspondences).
const ESSENTIAL_RANK_RATIO_MIN: f64 = 1e-10;

/// Imaginary part of an action-matrix eigenvalue, relative to `1 + |λ|`, up to which it counts
/// as a real root.
const ROOT_IMAGINARY_RELATIVE_MAX: f64 = 1e-6;

/// Squared sine of the angle between two rays below which they have no parallax and the
/// correspondence does not vote in the cheirality test.
const PARALLAX_SINE_SQUARED_MIN: f64 = 1e-12;

/// The relative pose of camera B with respect to camera A from an essential matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePose {
    /// `X_b = R·X_a + t`, with `‖t‖ = 1` (the scale of the baseline is not observable).
    pub b_from_a: Isometry3<f64>,
    /// Correspondences that triangulate in front of both cameras under this pose.
    pub inliers_in_front: usize,
}

// ---------------------------------------------------------------------------------------------
// Essential matrix
// ---------------------------------------------------------------------------------------------

fn homogeneous(p: [f64; 2]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], 1.0)
}

/// The Sampson distance with the sign of `x_bᵀ E x_a`. Written out in scalars: it is the inner
/// loop of the scoring and of the refinement.
fn signed_sampson(e: &Matrix3<f64>, c: &Correspondence) -> f64 {
    // Column-major: entry (row r, column s) is m[r + 3·s].
    let m = e.as_slice();
    let [xa, ya] = c.a;
    let [xb, yb] = c.b;
    let line_b = [
        m[0] * xa + m[3] * ya + m[6],
        m[1] * xa + m[4] * ya + m[7],
        m[2] * xa + m[5] * ya + m[8],
    ];
    let line_a = [m[0] * xb + m[1] * yb + m[2], m[3] * xb + m[4] * yb + m[5]];
    let algebraic = xb * line_b[0] + yb * line_b[1] + line_b[2];
    let gradient_squared = line_b[0] * line_b[0]
        + line_b[1] * line_b[1]
        + line_a[0] * line_a[0]
        + line_a[1] * line_a[1];
    if gradient_squared > 0.0 {
        algebraic / gradient_squared.sqrt()
    } else if algebraic == 0.0 {
        0.0
    } else {
        f64::INFINITY.copysign(algebraic)
    }
}

/// The Sampson distance of a correspondence (normalised coordinates) to the epipolar geometry of
/// `e`, in normalised units (see the module documentation); infinite when both epipolar lines
/// vanish but the constraint does not hold, NaN for non-finite input.
#[must_use]
pub fn sampson_distance(e: &Matrix3<f64>, correspondence: &Correspondence) -> f64 {
    signed_sampson(e, correspondence).abs()
}

/// Monomials of degree at most three in `(x, y, z)`, as exponents: the ten cubics first, then the
/// ten of degree ≤ 2, which are the basis of the quotient ring of the five-point problem.
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0],
    [2, 1, 0],
    [2, 0, 1],
    [1, 2, 0],
    [1, 1, 1],
    [1, 0, 2],
    [0, 3, 0],
    [0, 2, 1],
    [0, 1, 2],
    [0, 0, 3],
    [2, 0, 0],
    [1, 1, 0],
    [1, 0, 1],
    [0, 2, 0],
    [0, 1, 1],
    [0, 0, 2],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [0, 0, 0],
];

/// Number of cubic monomials, the leading block of [`MONOMIALS`].
const CUBIC_MONOMIALS: usize = 10;

/// Positions in [`MONOMIALS`] of `x`, `y`, `z` and `1`.
const MONOMIAL_X: usize = 16;
const MONOMIAL_Y: usize = 17;
const MONOMIAL_Z: usize = 18;
const MONOMIAL_ONE: usize = 19;

/// A polynomial of degree ≤ 3 in `(x, y, z)`, coefficients in the order of [`MONOMIALS`].
type Polynomial = [f64; 20];

/// Marker in [`PRODUCT_INDEX`] of a product above degree three.
const PRODUCT_OUT_OF_RANGE: u8 = u8::MAX;

/// `PRODUCT_INDEX[i][j]`: the position in [`MONOMIALS`] of monomial `i` times monomial `j`, or
/// [`PRODUCT_OUT_OF_RANGE`].
const PRODUCT_INDEX: [[u8; 20]; 20] = product_index();

const fn product_index() -> [[u8; 20]; 20] {
    let mut table = [[PRODUCT_OUT_OF_RANGE; 20]; 20];
    let mut i = 0;
    while i < 20 {
        let mut j = 0;
        while j < 20 {
            let exponent = [
                MONOMIALS[i][0] + MONOMIALS[j][0],
                MONOMIALS[i][1] + MONOMIALS[j][1],
                MONOMIALS[i][2] + MONOMIALS[j][2],
            ];
            let mut k = 0;
            while k < 20 {
                if MONOMIALS[k][0] == exponent[0]
                    && MONOMIALS[k][1] == exponent[1]
                    && MONOMIALS[k][2] == exponent[2]
                {
                    table[i][j] = k as u8;
                }
                k += 1;
            }
            j += 1;
        }
        i += 1;
    }
    table
}

fn polynomial_product(p: &Polynomial, q: &Polynomial) -> Polynomial {
    let mut product = [0.0; 20];
    for (i, &pi) in p.iter().enumerate() {
        if pi == 0.0 {
            continue;
        }
        for (j, &qj) in q.iter().enumerate() {
            // Products here never exceed degree three; a higher term would be dropped.
            let k = PRODUCT_INDEX[i][j];
            if qj != 0.0 && k != PRODUCT_OUT_OF_RANGE {
                product[usize::from(k)] += pi * qj;
            }
        }
    }
    product
}

fn polynomial_sum(p: &Polynomial, q: &Polynomial, q_factor: f64) -> Polynomial {
    let mut sum = *p;
    for (s, &qi) in sum.iter_mut().zip(q) {
        *s += q_factor * qi;
    }
    sum
}

/// Scales an essential-matrix candidate to unit-baseline scale, `‖E‖_F = √2`.
fn unit_baseline_scale(e: &Matrix3<f64>) -> Matrix3<f64> {
    let norm = e.norm();
    if norm > 0.0 {
        e * (std::f64::consts::SQRT_2 / norm)
    } else {
        *e
    }
}

/// The five-point solver on validated correspondences (see the module documentation): up to ten
/// candidates, none for a degenerate sample.
fn five_point(sample: &[&Correspondence]) -> Vec<Matrix3<f64>> {
    let n = sample.len();
    if n < ESSENTIAL_SAMPLE_SIZE {
        return Vec::new();
    }
    let mut design = DMatrix::zeros(n.max(MATRIX3_ENTRIES), MATRIX3_ENTRIES);
    for (i, c) in sample.iter().enumerate() {
        let x_a = homogeneous(c.a);
        let x_b = homogeneous(c.b);
        for r in 0..3 {
            for s in 0..3 {
                design[(i, 3 * r + s)] = x_b[r] * x_a[s];
            }
        }
    }
    let Ok(null) = right_singular(design) else {
        return Vec::new();
    };
    let rank_ratio = null.values[ESSENTIAL_SAMPLE_SIZE - 1] / null.values[0];
    if rank_ratio.is_nan() || rank_ratio < ESSENTIAL_RANK_RATIO_MIN {
        return Vec::new();
    }
    let basis: [&[f64]; 4] = [
        &null.vectors[5],
        &null.vectors[6],
        &null.vectors[7],
        &null.vectors[8],
    ];

    // E entries as linear polynomials in (x, y, z).
    let mut e = [[[0.0; 20]; 3]; 3];
    for (r, row) in e.iter_mut().enumerate() {
        for (s, entry) in row.iter_mut().enumerate() {
            let k = 3 * r + s;
            entry[MONOMIAL_X] = basis[0][k];
            entry[MONOMIAL_Y] = basis[1][k];
            entry[MONOMIAL_Z] = basis[2][k];
            entry[MONOMIAL_ONE] = basis[3][k];
        }
    }
    let minor = |r0: usize, r1: usize, s0: usize, s1: usize| {
        polynomial_sum(
            &polynomial_product(&e[r0][s0], &e[r1][s1]),
            &polynomial_product(&e[r0][s1], &e[r1][s0]),
            -1.0,
        )
    };
    let mut determinant = polynomial_product(&e[0][0], &minor(1, 2, 1, 2));
    determinant = polynomial_sum(
        &determinant,
        &polynomial_product(&e[0][1], &minor(1, 2, 0, 2)),
        -1.0,
    );
    determinant = polynomial_sum(
        &determinant,
        &polynomial_product(&e[0][2], &minor(1, 2, 0, 1)),
        1.0,
    );
    let mut e_et = [[[0.0; 20]; 3]; 3];
    for (e_et_row, e_i) in e_et.iter_mut().zip(&e) {
        for (entry, e_j) in e_et_row.iter_mut().zip(&e) {
            for (e_ik, e_jk) in e_i.iter().zip(e_j) {
                *entry = polynomial_sum(entry, &polynomial_product(e_ik, e_jk), 1.0);
            }
        }
    }
    let trace = polynomial_sum(
        &polynomial_sum(&e_et[0][0], &e_et[1][1], 1.0),
        &e_et[2][2],
        1.0,
    );
    let mut constraints = DMatrix::zeros(CUBIC_MONOMIALS, MONOMIALS.len());
    constraints.row_mut(0).copy_from_slice(&determinant);
    for (i, (e_i, e_et_i)) in e.iter().zip(&e_et).enumerate() {
        for (j, e_ij) in e_i.iter().enumerate() {
            let mut cubic = polynomial_product(&trace, e_ij);
            cubic.iter_mut().for_each(|v| *v = -*v);
            for (e_et_ik, e_k) in e_et_i.iter().zip(&e) {
                cubic = polynomial_sum(&cubic, &polynomial_product(e_et_ik, &e_k[j]), 2.0);
            }
            constraints.row_mut(1 + 3 * i + j).copy_from_slice(&cubic);
        }
    }
    if !constraints.iter().all(|v| v.is_finite()) {
        return Vec::new();
    }

    // Gauss–Jordan over the cubic monomials: cubicₖ = −Σⱼ reducedₖⱼ·basisⱼ.
    let cubic_block = constraints.columns(0, CUBIC_MONOMIALS).clone_owned();
    let basis_block = constraints
        .columns(CUBIC_MONOMIALS, MONOMIALS.len() - CUBIC_MONOMIALS)
        .clone_owned();
    let Some(reduced) = cubic_block.lu().solve(&basis_block) else {
        return Vec::new();
    };
    // Action matrix of multiplication by x on the basis [x², xy, xz, y², yz, z², x, y, z, 1]:
    // x times the first six basis monomials are the cubics x³, x²y, x²z, xy², xyz, xz²
    // (rows 0–5 of `reduced`); x·x, x·y, x·z, x·1 are basis monomials 0, 1, 2 and 6.
    let basis_size = MONOMIALS.len() - CUBIC_MONOMIALS;
    let mut action = DMatrix::zeros(basis_size, basis_size);
    for i in 0..6 {
        for j in 0..basis_size {
            action[(i, j)] = -reduced[(i, j)];
        }
    }
    action[(6, 0)] = 1.0;
    action[(7, 1)] = 1.0;
    action[(8, 2)] = 1.0;
    action[(9, 6)] = 1.0;
    if !action.iter().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let Some(schur) = Schur::try_new(action.clone(), f64::EPSILON, SCHUR_MAX_ITERATIONS) else {
        return Vec::new();
    };
    let to_matrix = |v: &[f64]| Matrix3::from_row_slice(v);
    let (mx, my, mz, mw) = (
        to_matrix(basis[0]),
        to_matrix(basis[1]),
        to_matrix(basis[2]),
        to_matrix(basis[3]),
    );
    let mut solutions = Vec::new();
    for eigenvalue in schur.complex_eigenvalues().iter() {
        if eigenvalue.im.abs() > ROOT_IMAGINARY_RELATIVE_MAX * (1.0 + eigenvalue.re.abs()) {
            continue;
        }
        let x = eigenvalue.re;
        let Some((y, z)) = root_y_z(&action, x) else {
            continue;
        };
        let candidate = unit_baseline_scale(&(mx * x + my * y + mz * z + mw));
        if is_finite3(&candidate) {
            solutions.push(candidate);
        }
    }
    solutions
}

/// `(y, z)` of the root with `x` = the real eigenvalue `x` of the action matrix.
///
/// The eigenvector is `b = [x², xy, xz, y², yz, z², x, y, z, 1]`; rows 6–9 of `action` hold
/// `x·x = x²`, `x·y = xy`, `x·z = xz`, `x·1 = x` exactly, so with `x` known rows 0–5 of
/// `action·b = x·b` are six linear equations in `(y, z, y², yz, z²)`, solved by least squares
/// (QR). This is the eigenvector, computed more cheaply than the null vector of `action − x·I`.
fn root_y_z(action: &DMatrix<f64>, x: f64) -> Option<(f64, f64)> {
    const EQUATIONS: usize = 6;
    const UNKNOWNS: usize = 5;
    let mut system = DMatrix::zeros(EQUATIONS, UNKNOWNS);
    let mut rhs = DVector::zeros(EQUATIONS);
    for i in 0..EQUATIONS {
        let a = |j: usize| action[(i, j)];
        let on_diagonal = |k: usize, value: f64| if i == k { value } else { 0.0 };
        system[(i, 0)] = a(1) * x + a(7) - on_diagonal(1, x * x);
        system[(i, 1)] = a(2) * x + a(8) - on_diagonal(2, x * x);
        system[(i, 2)] = a(3) - on_diagonal(3, x);
        system[(i, 3)] = a(4) - on_diagonal(4, x);
        system[(i, 4)] = a(5) - on_diagonal(5, x);
        rhs[i] = on_diagonal(0, x * x * x) - (a(0) * x * x + a(6) * x + a(9));
    }
    let qr = system.qr();
    let solution = qr.r().solve_upper_triangular(&qr.q().tr_mul(&rhs))?;
    let (y, z) = (solution[0], solution[1]);
    (y.is_finite() && z.is_finite()).then_some((y, z))
}

/// The essential matrices through five or more correspondences in normalised coordinates by the
/// five-point solver (see the module documentation): up to ten candidates, each scaled to
/// `‖E‖_F = √2`. With more than five correspondences the null space is the least-squares one.
/// A degenerate set (repeated correspondences, dependent constraints) has no candidates.
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] below five, [`GeometryError::NonFiniteCorrespondence`].
pub fn essential_five_point(
    correspondences_normalised: &[Correspondence],
) -> Result<Vec<Matrix3<f64>>, GeometryError> {
    validate(correspondences_normalised, ESSENTIAL_SAMPLE_SIZE)?;
    let refs: Vec<&Correspondence> = correspondences_normalised.iter().collect();
    Ok(five_point(&refs))
}

/// RANSAC candidate of [`estimate_essential`].
struct EssentialCandidate {
    essential: Matrix3<f64>,
}

impl RansacModel for EssentialCandidate {
    type Datum = Correspondence;
    const SAMPLE_SIZE: usize = ESSENTIAL_SAMPLE_SIZE;

    fn fit(sample: &[&Correspondence]) -> Vec<Self> {
        five_point(sample)
            .into_iter()
            .map(|essential| Self { essential })
            .collect()
    }

    fn residual(&self, datum: &Correspondence) -> f64 {
        sampson_distance(&self.essential, datum)
    }
}

/// `U` and `V` of `E = U·diag(σ₁, σ₂, σ₃)·Vᵀ`, both proper rotations (the sign of `E` is free).
fn essential_frame(e: &Matrix3<f64>) -> Result<(Matrix3<f64>, Matrix3<f64>), GeometryError> {
    let svd = svd3(e)?;
    if svd.singular_values[0].is_nan() || svd.singular_values[0] <= 0.0 {
        return Err(GeometryError::NotEssential {
            singular_values: svd.singular_values,
        });
    }
    let u = if svd.u.determinant() < 0.0 {
        -svd.u
    } else {
        svd.u
    };
    let v = if svd.v.determinant() < 0.0 {
        -svd.v
    } else {
        svd.v
    };
    Ok((u, v))
}

/// Sampson distances as least squares over rotations of `U` and `V` in `E = U·diag(1,1,0)·Vᵀ`.
struct SampsonProblem<'a> {
    correspondences: &'a [Correspondence],
    u: Matrix3<f64>,
    v: Matrix3<f64>,
}

/// Parameters of [`SampsonProblem`]: a rotation vector for `U`, one for `V`.
const SAMPSON_PARAMETERS: usize = 6;

impl SampsonProblem<'_> {
    fn essential(&self, parameters: &DVector<f64>) -> Matrix3<f64> {
        let rotate = |offset: usize| {
            Rotation3::new(Vector3::new(
                parameters[offset],
                parameters[offset + 1],
                parameters[offset + 2],
            ))
        };
        let u = self.u * rotate(0).matrix();
        let v = self.v * rotate(3).matrix();
        u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * v.transpose()
    }
}

impl LeastSquares for SampsonProblem<'_> {
    fn parameter_count(&self) -> usize {
        SAMPSON_PARAMETERS
    }

    fn residual_count(&self) -> usize {
        self.correspondences.len()
    }

    fn residuals(&self, parameters: &DVector<f64>, residuals: &mut DVector<f64>) {
        let e = self.essential(parameters);
        for (r, c) in residuals.iter_mut().zip(self.correspondences) {
            *r = signed_sampson(&e, c);
        }
    }
}

/// Refines `e` by Levenberg–Marquardt on the Sampson distances of the correspondences
/// (normalised coordinates), on the essential manifold (see the module documentation). Returns
/// the refined essential matrix (singular values `(1, 1, 0)`) and the root-mean-square Sampson
/// distance in normalised units.
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] below six (the problem has six parameters),
/// [`GeometryError::NonFiniteCorrespondence`], [`GeometryError::NonFiniteMatrix`] or
/// [`GeometryError::NotEssential`] for a non-finite or zero `e`, [`GeometryError::Refinement`]
/// when the distances at `e` are not finite.
pub fn refine_essential(
    e: &Matrix3<f64>,
    correspondences_normalised: &[Correspondence],
) -> Result<(Matrix3<f64>, f64), GeometryError> {
    validate(correspondences_normalised, SAMPSON_PARAMETERS)?;
    let (u, v) = essential_frame(e)?;
    let problem = SampsonProblem {
        correspondences: correspondences_normalised,
        u,
        v,
    };
    let solution = lm::minimise(
        &problem,
        DVector::zeros(SAMPSON_PARAMETERS),
        &LmOptions::default(),
    )?;
    Ok((problem.essential(&solution.parameters), solution.rms()))
}

/// Robust essential matrix from correspondences in **normalised** coordinates (undistorted,
/// `K⁻¹` applied), as MATLAB's `estimateEssentialMatrix`: MSAC (by default) over five-point
/// samples with the Sampson distance as residual. `options.threshold` is in normalised units: a
/// pixel threshold divided by the focal length in pixels. Then, up to three rounds while the
/// inlier set changes: [`refine_essential`] on the inliers, inliers recomputed. The result holds
/// `E` (singular values `(1, 1, 0)`, `x_bᵀ E x_a = 0`), its inliers and their Sampson distances.
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] below five, [`GeometryError::NonFiniteCorrespondence`],
/// [`GeometryError::Ransac`] when no model is found, the options are invalid, or the inliers are
/// fewer than required.
pub fn estimate_essential(
    correspondences_normalised: &[Correspondence],
    options: &RansacOptions,
) -> Result<RansacResult<Matrix3<f64>>, GeometryError> {
    let correspondences = correspondences_normalised;
    validate(correspondences, ESSENTIAL_SAMPLE_SIZE)?;
    let found = ransac::ransac::<EssentialCandidate>(correspondences, options)?;
    let needed = ESSENTIAL_SAMPLE_SIZE.max(options.min_inliers);
    let found = found.map(|candidate| candidate.essential);
    Ok(refine_on_inliers(
        correspondences,
        options.threshold,
        needed,
        found,
        |e, fit_set| {
            refine_essential(e, fit_set)
                .ok()
                .map(|(refined, _)| refined)
        },
        sampson_distance,
    ))
}

/// Whether the correspondence triangulates in front of both cameras under `X_b = R·X_a + t`:
/// the depths `λ_a`, `λ_b` minimising `‖λ_a·R·x_a + t − λ_b·x_b‖` are both positive. Rays without
/// parallax do not count.
fn is_in_front(rotation: &Matrix3<f64>, translation: &Vector3<f64>, c: &Correspondence) -> bool {
    let ray_a = rotation * homogeneous(c.a);
    let ray_b = homogeneous(c.b);
    let aa = ray_a.norm_squared();
    let ab = ray_a.dot(&ray_b);
    let bb = ray_b.norm_squared();
    let determinant = aa * bb - ab * ab;
    if determinant.is_nan() || determinant <= PARALLAX_SINE_SQUARED_MIN * aa * bb {
        return false;
    }
    let p = -ray_a.dot(translation);
    let q = ray_b.dot(translation);
    let depth_a = (p * bb + ab * q) / determinant;
    let depth_b = (aa * q + ab * p) / determinant;
    depth_a > 0.0 && depth_b > 0.0
}

/// The relative pose `b_from_a` of an essential matrix: of the four `(R, ±t)` with
/// `R ∈ {U·W·Vᵀ, U·Wᵀ·Vᵀ}` and `t = ±u₃`, the one under which most of the correspondences
/// (normalised coordinates; pass the inliers) triangulate in front of both cameras. `t` is a unit
/// vector. Ties go to the first candidate in that order.
///
/// # Errors
///
/// [`GeometryError::TooFewCorrespondences`] for none, [`GeometryError::NonFiniteCorrespondence`],
/// [`GeometryError::NonFiniteMatrix`] or [`GeometryError::NotEssential`] for a non-finite or
/// zero `e`, [`GeometryError::NoPointInFront`] when no candidate has a point in front.
pub fn decompose_essential(
    e: &Matrix3<f64>,
    correspondences_normalised: &[Correspondence],
) -> Result<RelativePose, GeometryError> {
    let correspondences = correspondences_normalised;
    validate(correspondences, 1)?;
    let (u, v) = essential_frame(e)?;
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let baseline: Vector3<f64> = u.column(2).into_owned();
    let mut best: Option<(Matrix3<f64>, Vector3<f64>, usize)> = None;
    for rotation in [u * w * v.transpose(), u * w.transpose() * v.transpose()] {
        for translation in [baseline, -baseline] {
            let count = correspondences
                .iter()
                .filter(|c| is_in_front(&rotation, &translation, c))
                .count();
            if best.as_ref().is_none_or(|&(_, _, most)| count > most) {
                best = Some((rotation, translation, count));
            }
        }
    }
    let Some((rotation, translation, inliers_in_front)) = best.filter(|b| b.2 > 0) else {
        return Err(GeometryError::NoPointInFront {
            correspondences: correspondences.len(),
        });
    };
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    Ok(RelativePose {
        b_from_a: Isometry3::from_parts(Translation3::from(translation), rotation),
        inliers_in_front,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::standard_normal;
    use crate::vision::geometry::two_view::subset;

    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    // ---- essential matrix ----

    fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
    }

    fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        loop {
            let v = Vector3::new(
                2.0 * rng.random::<f64>() - 1.0,
                2.0 * rng.random::<f64>() - 1.0,
                2.0 * rng.random::<f64>() - 1.0,
            );
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return v / n;
            }
        }
    }

    /// A random relative pose with rotation up to `max_angle_rad` and a baseline of `baseline`.
    fn random_pose(
        rng: &mut ChaCha8Rng,
        max_angle_rad: f64,
        baseline: f64,
    ) -> (Rotation3<f64>, Vector3<f64>) {
        let axis = random_unit(rng);
        let angle = rng.random::<f64>() * max_angle_rad;
        (Rotation3::new(axis * angle), random_unit(rng) * baseline)
    }

    /// A point 1–5 m in front of camera A, visible (|x|, |y| < 0.5) in both cameras.
    fn visible_point(
        rng: &mut ChaCha8Rng,
        rotation: &Rotation3<f64>,
        translation: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        loop {
            let z = 1.0 + 4.0 * rng.random::<f64>();
            let x = (rng.random::<f64>() - 0.5) * z;
            let y = (rng.random::<f64>() - 0.5) * z;
            let in_a = Vector3::new(x, y, z);
            let in_b = rotation * in_a + translation;
            if in_b.z > 0.5 && (in_b.x / in_b.z).abs() < 0.6 && (in_b.y / in_b.z).abs() < 0.6 {
                return (in_a, in_b);
            }
        }
    }

    fn project(p: &Vector3<f64>) -> [f64; 2] {
        [p.x / p.z, p.y / p.z]
    }

    /// Distance between two essential matrices up to scale and sign.
    fn essential_distance(e: &Matrix3<f64>, truth: &Matrix3<f64>) -> f64 {
        let e = e / e.norm();
        let t = truth / truth.norm();
        (e - t).norm().min((e + t).norm())
    }

    #[test]
    fn the_five_point_solver_solves_random_minimal_problems() {
        const PROBLEMS: usize = 200;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut solved = 0;
        let mut most_candidates = 0;
        for _ in 0..PROBLEMS {
            let (rotation, translation) = random_pose(&mut rng, 20_f64.to_radians(), 0.5);
            let truth = skew(&translation) * rotation.matrix();
            let sample: Vec<Correspondence> = (0..5)
                .map(|_| {
                    let (in_a, in_b) = visible_point(&mut rng, &rotation, &translation);
                    Correspondence {
                        a: project(&in_a),
                        b: project(&in_b),
                    }
                })
                .collect();
            let candidates = essential_five_point(&sample).unwrap();
            most_candidates = most_candidates.max(candidates.len());
            for e in &candidates {
                for c in &sample {
                    assert!(sampson_distance(e, c) < 1e-6);
                }
            }
            if candidates
                .iter()
                .any(|e| essential_distance(e, &truth) < 1e-6)
            {
                solved += 1;
            }
        }
        assert!(most_candidates <= 10);
        assert!(solved >= PROBLEMS - 2, "{solved} of {PROBLEMS} solved");
    }

    /// A synthetic two-view scene: returns the correspondences, the true inliers, `R`, `t`.
    fn two_view_scene(
        seed: u64,
        count: usize,
        noise: f64,
        outlier_every: usize,
    ) -> (
        Vec<Correspondence>,
        Vec<usize>,
        Rotation3<f64>,
        Vector3<f64>,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (rotation, translation) = random_pose(&mut rng, 20_f64.to_radians(), 0.5);
        let truth = skew(&translation) * rotation.matrix();
        let mut correspondences = Vec::new();
        let mut inliers = Vec::new();
        for i in 0..count {
            let (in_a, in_b) = visible_point(&mut rng, &rotation, &translation);
            let a = project(&in_a);
            if outlier_every > 0 && i % outlier_every < 3 {
                // A wrong match: anywhere in B, clearly off the epipolar line.
                loop {
                    let b = [rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5];
                    let c = Correspondence { a, b };
                    if sampson_distance(&truth, &c) > 0.01 {
                        correspondences.push(c);
                        break;
                    }
                }
            } else {
                inliers.push(i);
                let b = project(&in_b);
                correspondences.push(Correspondence {
                    a: [
                        a[0] + noise * standard_normal(&mut rng),
                        a[1] + noise * standard_normal(&mut rng),
                    ],
                    b: [
                        b[0] + noise * standard_normal(&mut rng),
                        b[1] + noise * standard_normal(&mut rng),
                    ],
                });
            }
        }
        (correspondences, inliers, rotation, translation)
    }

    #[test]
    fn robust_essential_matrix_and_pose_under_noise_and_thirty_percent_outliers() {
        const FOCAL_PX: f64 = 1000.0;
        const NOISE: f64 = 0.5 / FOCAL_PX;
        const THRESHOLD: f64 = 1.5 / FOCAL_PX;
        for seed in [11, 12, 13] {
            // i % 10 < 3: 30 % outliers.
            let (correspondences, truth, rotation, translation) =
                two_view_scene(seed, 200, NOISE, 10);
            let result =
                estimate_essential(&correspondences, &RansacOptions::new(THRESHOLD)).unwrap();
            let e = result.model;
            let true_e = skew(&translation) * rotation.matrix();
            assert!(essential_distance(&e, &true_e) < 0.02, "{e} vs {true_e}");
            let s = svd3(&e).unwrap().singular_values;
            assert!((s[0] - 1.0).abs() < 1e-9 && (s[1] - 1.0).abs() < 1e-9 && s[2] < 1e-9);

            let true_positives = result
                .inliers
                .iter()
                .filter(|i| truth.binary_search(i).is_ok())
                .count();
            let recall = true_positives as f64 / truth.len() as f64;
            assert!(recall >= 0.95, "seed {seed}: recall {recall}");
            assert!(true_positives as f64 >= 0.97 * result.inliers.len() as f64);
            assert_eq!(result.residuals.len(), result.inliers.len());
            for (&i, &r) in result.inliers.iter().zip(&result.residuals) {
                let c = &correspondences[i];
                assert!(r < THRESHOLD);
                let algebraic = homogeneous(c.b).dot(&(e * homogeneous(c.a)));
                assert!(algebraic.abs() < 5.0 * THRESHOLD, "{algebraic}");
            }

            let inliers = subset(&correspondences, &result.inliers);
            let pose = decompose_essential(&e, &inliers).unwrap();
            let rotation_error_deg = pose
                .b_from_a
                .rotation
                .angle_to(&UnitQuaternion::from_rotation_matrix(&rotation))
                .to_degrees();
            let t = pose.b_from_a.translation.vector;
            let translation_error_deg = t.angle(&translation).to_degrees();
            assert!(
                rotation_error_deg < 0.5,
                "seed {seed}: {rotation_error_deg}°"
            );
            assert!(
                translation_error_deg < 2.0,
                "seed {seed}: {translation_error_deg}°"
            );
            assert!((t.norm() - 1.0).abs() < 1e-12);
            assert!(pose.inliers_in_front as f64 >= 0.95 * inliers.len() as f64);
        }
    }

    #[test]
    fn decomposition_of_an_exact_essential_matrix_recovers_the_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for _ in 0..20 {
            let (rotation, translation) = random_pose(&mut rng, 20_f64.to_radians(), 0.3);
            let e = skew(&translation) * rotation.matrix();
            let correspondences: Vec<Correspondence> = (0..30)
                .map(|_| {
                    let (in_a, in_b) = visible_point(&mut rng, &rotation, &translation);
                    Correspondence {
                        a: project(&in_a),
                        b: project(&in_b),
                    }
                })
                .collect();
            for scaled in [e, -3.0 * e] {
                let pose = decompose_essential(&scaled, &correspondences).unwrap();
                assert_eq!(pose.inliers_in_front, 30);
                let r_error = pose
                    .b_from_a
                    .rotation
                    .angle_to(&UnitQuaternion::from_rotation_matrix(&rotation));
                assert!(r_error < 1e-9, "{r_error}");
                let t_error = (pose.b_from_a.translation.vector - translation.normalize()).norm();
                assert!(t_error < 1e-9, "{t_error}");
            }
        }
    }

    #[test]
    fn degenerate_essential_input_is_an_error_not_a_model() {
        let (correspondences, _, _, _) = two_view_scene(31, 20, 0.0, 0);
        assert!(matches!(
            estimate_essential(&correspondences[..4], &RansacOptions::new(1e-3)),
            Err(GeometryError::TooFewCorrespondences {
                given: 4,
                needed: 5
            })
        ));
        assert!(matches!(
            essential_five_point(&correspondences[..4]),
            Err(GeometryError::TooFewCorrespondences {
                given: 4,
                needed: 5
            })
        ));
        let mut with_nan = correspondences.clone();
        with_nan[7].a[0] = f64::NAN;
        assert!(matches!(
            estimate_essential(&with_nan, &RansacOptions::new(1e-3)),
            Err(GeometryError::NonFiniteCorrespondence { index: 7, .. })
        ));
        assert!(decompose_essential(&Matrix3::identity(), &with_nan).is_err());
        // All identical: every sample is degenerate, so no model.
        let identical = vec![correspondences[0]; 12];
        assert!(essential_five_point(&identical[..5]).unwrap().is_empty());
        assert!(estimate_essential(&identical, &RansacOptions::new(1e-3)).is_err());
        // A duplicate in a five-point sample leaves too few constraints.
        let mut duplicated = correspondences[..5].to_vec();
        duplicated[4] = duplicated[0];
        assert!(essential_five_point(&duplicated).unwrap().is_empty());
        // Bad matrices.
        assert!(matches!(
            decompose_essential(&Matrix3::zeros(), &correspondences),
            Err(GeometryError::NotEssential { .. })
        ));
        assert_eq!(
            decompose_essential(&Matrix3::from_element(f64::INFINITY), &correspondences)
                .unwrap_err(),
            GeometryError::NonFiniteMatrix
        );
        assert!(matches!(
            decompose_essential(&Matrix3::identity(), &[]),
            Err(GeometryError::TooFewCorrespondences {
                given: 0,
                needed: 1
            })
        ));
        // Huge but finite coordinates do not panic.
        let huge: Vec<Correspondence> = correspondences
            .iter()
            .map(|c| Correspondence {
                a: [c.a[0] * 1e200, 1e200],
                b: c.b,
            })
            .collect();
        let _ = estimate_essential(&huge, &RansacOptions::new(1e-3));
        let _ = essential_five_point(&huge);
    }
}
