//! Levenberg–Marquardt for the small dense least-squares problems of calibration and robust
//! estimation: camera intrinsics with board poses, stereo extrinsics, PnP, homography refinement.
//!
//! Minimises `½·‖r(p)‖²` over the parameters `p` for a residual vector `r`. Each iteration solves
//! `(JᵀJ + λ·D)·δ = −Jᵀr` by Cholesky, with `D = diag(JᵀJ)` (Marquardt's scaling, floored so that
//! a parameter the residuals do not see still gets damped), and adapts λ by Nielsen's rule: a step
//! that lowers the cost is taken and λ shrinks by the gain ratio; a step that does not is refused and
//! λ grows, doubling its growth factor each refusal.
//!
//! The problem supplies residuals and, optionally, an analytic Jacobian; otherwise central finite
//! differences are used. Everything is bounded by [`LmOptions::max_iterations`]; non-finite
//! residuals stop the solve with [`LmError`] instead of propagating NaN.

use nalgebra::{DMatrix, DVector};

/// Relative step of the central finite differences of [`LeastSquares::jacobian`]'s default.
const FINITE_DIFFERENCE_RELATIVE_STEP: f64 = 1e-6;

/// Smallest absolute finite-difference step, for parameters at or near zero.
const FINITE_DIFFERENCE_MIN_STEP: f64 = 1e-9;

/// Floor of the diagonal scaling `D`, relative to the largest diagonal entry of `JᵀJ`.
const DAMPING_FLOOR_RELATIVE: f64 = 1e-12;

/// Absolute floor of the diagonal scaling `D`, when `JᵀJ` is all zero.
const DAMPING_FLOOR_ABSOLUTE: f64 = 1e-30;

/// Growth factor of λ after the first refused step (Nielsen's ν₀).
const DAMPING_GROWTH_INITIAL: f64 = 2.0;

/// Largest λ tried before the solve gives up on finding a step that lowers the cost.
const DAMPING_MAX: f64 = 1e32;

/// A least-squares problem: a residual vector of a parameter vector.
pub trait LeastSquares {
    /// Number of parameters.
    fn parameter_count(&self) -> usize;

    /// Number of residuals.
    fn residual_count(&self) -> usize;

    /// Writes the residuals at `parameters` into `residuals` (length [`Self::residual_count`]).
    fn residuals(&self, parameters: &DVector<f64>, residuals: &mut DVector<f64>);

    /// Writes `∂r/∂p` at `parameters` into `jacobian` (residuals × parameters). The default uses
    /// central finite differences; override it where an analytic Jacobian is cheap.
    fn jacobian(&self, parameters: &DVector<f64>, jacobian: &mut DMatrix<f64>) {
        let mut probe = parameters.clone();
        let mut plus = DVector::zeros(self.residual_count());
        let mut minus = DVector::zeros(self.residual_count());
        for column in 0..self.parameter_count() {
            let value = parameters[column];
            let step =
                (value.abs() * FINITE_DIFFERENCE_RELATIVE_STEP).max(FINITE_DIFFERENCE_MIN_STEP);
            probe[column] = value + step;
            self.residuals(&probe, &mut plus);
            probe[column] = value - step;
            self.residuals(&probe, &mut minus);
            probe[column] = value;
            let derivative = (&plus - &minus) / (2.0 * step);
            jacobian.set_column(column, &derivative);
        }
    }
}

/// When the solve stops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    /// Upper bound on iterations (accepted and refused steps together).
    pub max_iterations: u32,
    /// Stop when the largest entry of `|Jᵀr|` falls below this.
    pub gradient_tolerance: f64,
    /// Stop when a step's norm falls below this times `(‖p‖ + this)`.
    pub step_tolerance: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction of it.
    pub cost_tolerance: f64,
    /// λ at the start (relative: the step solves `(JᵀJ + λ·diag(JᵀJ))·δ = −Jᵀr`).
    pub initial_damping: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            gradient_tolerance: 1e-12,
            step_tolerance: 1e-12,
            cost_tolerance: 1e-14,
            initial_damping: 1e-3,
        }
    }
}

/// Why the solve stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// The gradient is below [`LmOptions::gradient_tolerance`].
    Gradient,
    /// The step is below [`LmOptions::step_tolerance`].
    Step,
    /// The cost decrease is below [`LmOptions::cost_tolerance`].
    Cost,
    /// No damping found a step that lowers the cost: the parameters are at a minimum to working
    /// precision.
    NoDescent,
    /// [`LmOptions::max_iterations`] ran out.
    IterationLimit,
}

/// The result of a solve.
#[derive(Debug, Clone, PartialEq)]
pub struct LmSolution {
    /// The parameters found.
    pub parameters: DVector<f64>,
    /// `½·‖r‖²` at the start.
    pub initial_cost: f64,
    /// `½·‖r‖²` at [`LmSolution::parameters`].
    pub cost: f64,
    /// The residuals at [`LmSolution::parameters`].
    pub residuals: DVector<f64>,
    /// Iterations run.
    pub iterations: u32,
    /// Why it stopped.
    pub termination: Termination,
}

impl LmSolution {
    /// Root-mean-square of the residuals.
    #[must_use]
    pub fn rms(&self) -> f64 {
        if self.residuals.is_empty() {
            return 0.0;
        }
        (self.residuals.norm_squared() / self.residuals.len() as f64).sqrt()
    }
}

/// Errors of [`minimise`].
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LmError {
    /// The initial parameter vector does not have [`LeastSquares::parameter_count`] entries.
    #[error("{given} initial parameters given, the problem has {expected}")]
    ParameterCount { given: usize, expected: usize },
    /// Fewer residuals than parameters: the problem is under-determined.
    #[error("{residuals} residuals cannot determine {parameters} parameters")]
    UnderDetermined { residuals: usize, parameters: usize },
    /// The residuals at the initial parameters are not all finite.
    #[error("the residuals at the initial parameters are not finite")]
    NonFiniteStart,
}

/// Minimises `½·‖r(p)‖²` from `initial` (see the module documentation).
///
/// A step whose residuals are not finite is refused like a step that raises the cost.
///
/// # Errors
///
/// [`LmError`] when the initial vector has the wrong length, the problem has fewer residuals than
/// parameters, or the starting residuals are not finite.
pub fn minimise<P: LeastSquares + ?Sized>(
    problem: &P,
    initial: DVector<f64>,
    options: &LmOptions,
) -> Result<LmSolution, LmError> {
    let parameter_count = problem.parameter_count();
    let residual_count = problem.residual_count();
    if initial.len() != parameter_count {
        return Err(LmError::ParameterCount {
            given: initial.len(),
            expected: parameter_count,
        });
    }
    if residual_count < parameter_count {
        return Err(LmError::UnderDetermined {
            residuals: residual_count,
            parameters: parameter_count,
        });
    }
    let mut parameters = initial;
    let mut residuals = DVector::zeros(residual_count);
    problem.residuals(&parameters, &mut residuals);
    if !residuals.iter().all(|r| r.is_finite()) {
        return Err(LmError::NonFiniteStart);
    }
    let mut cost = 0.5 * residuals.norm_squared();
    let initial_cost = cost;

    let mut jacobian = DMatrix::zeros(residual_count, parameter_count);
    let mut trial_residuals = DVector::zeros(residual_count);
    let mut damping: Option<f64> = None;
    let mut growth = DAMPING_GROWTH_INITIAL;
    let mut iterations = 0;
    let mut refresh_jacobian = true;
    let mut normal = DMatrix::zeros(parameter_count, parameter_count);
    let mut gradient = DVector::zeros(parameter_count);

    let termination = loop {
        if iterations >= options.max_iterations {
            break Termination::IterationLimit;
        }
        iterations += 1;
        if refresh_jacobian {
            problem.jacobian(&parameters, &mut jacobian);
            // `transpose() * _` reaches the optimised matrix product even in debug builds.
            normal = jacobian.transpose() * &jacobian;
            gradient = jacobian.transpose() * &residuals;
            refresh_jacobian = false;
        }
        if gradient.amax() < options.gradient_tolerance || cost == 0.0 {
            break Termination::Gradient;
        }
        let diagonal_max = normal.diagonal().amax();
        let floor = (diagonal_max * DAMPING_FLOOR_RELATIVE).max(DAMPING_FLOOR_ABSOLUTE);
        // λ is relative: the scaling D = diag(JᵀJ) already carries the problem's units.
        let lambda = *damping.get_or_insert(options.initial_damping);
        if lambda > DAMPING_MAX {
            break Termination::NoDescent;
        }

        let mut damped = normal.clone();
        for i in 0..parameter_count {
            damped[(i, i)] += lambda * normal[(i, i)].max(floor);
        }
        let step = damped.cholesky().map(|c| c.solve(&(-&gradient)));
        let Some(step) = step.filter(|s| s.iter().all(|v| v.is_finite())) else {
            damping = Some(lambda * growth);
            growth *= 2.0;
            continue;
        };
        if step.norm() < options.step_tolerance * (parameters.norm() + options.step_tolerance) {
            break Termination::Step;
        }

        let trial = &parameters + &step;
        problem.residuals(&trial, &mut trial_residuals);
        let trial_cost = 0.5 * trial_residuals.norm_squared();
        // The decrease the linear model predicts: −δᵀJᵀr − ½·δᵀJᵀJδ.
        let predicted = -step.dot(&gradient) - 0.5 * step.dot(&(&normal * &step));
        let accepted = trial_cost.is_finite() && trial_cost < cost && predicted > 0.0;
        if !accepted {
            damping = Some(lambda * growth);
            growth *= 2.0;
            continue;
        }
        let gain = (cost - trial_cost) / predicted;
        let relative_decrease = (cost - trial_cost) / cost;
        parameters = trial;
        std::mem::swap(&mut residuals, &mut trial_residuals);
        cost = trial_cost;
        refresh_jacobian = true;
        damping = Some(lambda * (1.0_f64 / 3.0).max(1.0 - (2.0 * gain - 1.0).powi(3)));
        growth = DAMPING_GROWTH_INITIAL;
        if relative_decrease < options.cost_tolerance {
            break Termination::Cost;
        }
    };

    Ok(LmSolution {
        parameters,
        initial_cost,
        cost,
        residuals,
        iterations,
        termination,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock's valley as residuals `[10·(y − x²), 1 − x]`.
    struct Rosenbrock;

    impl LeastSquares for Rosenbrock {
        fn parameter_count(&self) -> usize {
            2
        }
        fn residual_count(&self) -> usize {
            2
        }
        fn residuals(&self, p: &DVector<f64>, r: &mut DVector<f64>) {
            r[0] = 10.0 * (p[1] - p[0] * p[0]);
            r[1] = 1.0 - p[0];
        }
    }

    /// Fit of `y = a·exp(b·t)` to exact samples, with an analytic Jacobian.
    struct Exponential {
        samples: Vec<(f64, f64)>,
    }

    impl LeastSquares for Exponential {
        fn parameter_count(&self) -> usize {
            2
        }
        fn residual_count(&self) -> usize {
            self.samples.len()
        }
        fn residuals(&self, p: &DVector<f64>, r: &mut DVector<f64>) {
            for (i, &(t, y)) in self.samples.iter().enumerate() {
                r[i] = p[0] * (p[1] * t).exp() - y;
            }
        }
        fn jacobian(&self, p: &DVector<f64>, j: &mut DMatrix<f64>) {
            for (i, &(t, _)) in self.samples.iter().enumerate() {
                j[(i, 0)] = (p[1] * t).exp();
                j[(i, 1)] = p[0] * t * (p[1] * t).exp();
            }
        }
    }

    #[test]
    fn finds_the_minimum_of_rosenbrocks_valley() {
        let solution = minimise(
            &Rosenbrock,
            DVector::from_vec(vec![-1.2, 1.0]),
            &LmOptions::default(),
        )
        .unwrap();
        assert!((solution.parameters[0] - 1.0).abs() < 1e-9, "{solution:?}");
        assert!((solution.parameters[1] - 1.0).abs() < 1e-9, "{solution:?}");
        assert!(solution.cost < 1e-20);
        assert!(solution.initial_cost > 1.0);
    }

    #[test]
    fn analytic_and_numeric_jacobians_agree_and_fit_an_exponential() {
        let samples: Vec<_> = (0..20)
            .map(|i| {
                let t = f64::from(i) * 0.1;
                (t, 2.5 * (-1.3 * t).exp())
            })
            .collect();
        let problem = Exponential { samples };
        let p = DVector::from_vec(vec![1.7, -0.4]);
        let mut analytic = DMatrix::zeros(20, 2);
        problem.jacobian(&p, &mut analytic);
        struct Numeric<'a>(&'a Exponential);
        impl LeastSquares for Numeric<'_> {
            fn parameter_count(&self) -> usize {
                2
            }
            fn residual_count(&self) -> usize {
                self.0.residual_count()
            }
            fn residuals(&self, p: &DVector<f64>, r: &mut DVector<f64>) {
                self.0.residuals(p, r);
            }
        }
        let mut numeric = DMatrix::zeros(20, 2);
        Numeric(&problem).jacobian(&p, &mut numeric);
        assert!((analytic - numeric).amax() < 1e-7);

        let solution = minimise(
            &problem,
            DVector::from_vec(vec![1.0, 0.0]),
            &LmOptions::default(),
        )
        .unwrap();
        assert!((solution.parameters[0] - 2.5).abs() < 1e-10, "{solution:?}");
        assert!((solution.parameters[1] + 1.3).abs() < 1e-10, "{solution:?}");
        assert!(solution.rms() < 1e-10);
    }

    /// A parabola `a·x² + b` over x up to 4000 px: the Jacobian's columns differ by 10¹³ in scale.
    /// A damping scaled twice by diag(JᵀJ) once starved the small column's steps (regression).
    struct MixedScales;

    impl LeastSquares for MixedScales {
        fn parameter_count(&self) -> usize {
            2
        }
        fn residual_count(&self) -> usize {
            50
        }
        fn residuals(&self, p: &DVector<f64>, r: &mut DVector<f64>) {
            for i in 0..50 {
                let x = f64::from(i) * 80.0;
                r[i as usize] = p[0] * x * x + p[1] - (2e-4 * x * x + 12.0);
            }
        }
    }

    #[test]
    fn columns_of_very_different_scale_converge_in_a_few_steps() {
        let solution = minimise(
            &MixedScales,
            DVector::from_vec(vec![2e-4, 0.0]),
            &LmOptions::default(),
        )
        .unwrap();
        assert!((solution.parameters[1] - 12.0).abs() < 1e-6, "{solution:?}");
        // A linear problem: a handful of steps once λ has settled.
        assert!(solution.iterations <= 12, "{solution:?}");
    }

    #[test]
    fn bad_starts_are_errors() {
        let err = minimise(
            &Rosenbrock,
            DVector::from_vec(vec![1.0]),
            &LmOptions::default(),
        );
        assert_eq!(
            err,
            Err(LmError::ParameterCount {
                given: 1,
                expected: 2
            })
        );
        let err = minimise(
            &Rosenbrock,
            DVector::from_vec(vec![f64::NAN, 1.0]),
            &LmOptions::default(),
        );
        assert_eq!(err, Err(LmError::NonFiniteStart));
        let problem = Exponential {
            samples: vec![(0.0, 1.0)],
        };
        let err = minimise(
            &problem,
            DVector::from_vec(vec![1.0, 1.0]),
            &LmOptions::default(),
        );
        assert_eq!(
            err,
            Err(LmError::UnderDetermined {
                residuals: 1,
                parameters: 2
            })
        );
    }

    #[test]
    fn the_iteration_limit_is_kept() {
        let options = LmOptions {
            max_iterations: 3,
            ..LmOptions::default()
        };
        let solution = minimise(&Rosenbrock, DVector::from_vec(vec![-1.2, 1.0]), &options).unwrap();
        assert_eq!(solution.iterations, 3);
        assert_eq!(solution.termination, Termination::IterationLimit);
        assert!(solution.cost <= solution.initial_cost);
    }
}
