//! Means with 95% confidence intervals (Student's t) over independent runs.

use serde::Serialize;

/// Mean, sample std, and the half-width of the 95% confidence interval of the mean.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimate {
    pub mean: f64,
    pub std: f64,
    /// Half-width: the interval is `mean ± ci95`. Zero for a single run (no spread to estimate).
    pub ci95: f64,
    pub n: usize,
}

/// `mean ± ci95` to three decimals (the mean alone for a single run); `lost` where the mean is
/// not finite (a run that lost the feature has no error to average).
impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if !self.mean.is_finite() {
            write!(f, "lost")
        } else if self.n > 1 {
            write!(f, "{:.3} ± {:.3}", self.mean, self.ci95)
        } else {
            write!(f, "{:.3}", self.mean)
        }
    }
}

/// Two-sided 97.5% quantile of Student's t with `df` degrees of freedom.
pub fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => T[df - 1],
        31..=60 => 2.000 + (2.042 - 2.000) * (60 - df) as f64 / 30.0,
        61..=120 => 1.980 + (2.000 - 1.980) * (120 - df) as f64 / 60.0,
        _ => 1.960,
    }
}

/// The estimate of the mean of `xs`.
///
/// # Example
/// ```
/// let e = visor_core::eval::estimate(&[1.0, 2.0, 3.0]);
/// assert!((e.mean - 2.0).abs() < 1e-12 && (e.ci95 - 4.303 / 3f64.sqrt()).abs() < 1e-9);
/// ```
pub fn estimate(xs: &[f64]) -> Estimate {
    let n = xs.len();
    if n == 0 {
        return Estimate {
            mean: f64::NAN,
            std: f64::NAN,
            ci95: f64::NAN,
            n,
        };
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Estimate {
            mean,
            std: 0.0,
            ci95: 0.0,
            n,
        };
    }
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    Estimate {
        mean,
        std,
        ci95: t975(n - 1) * std / (n as f64).sqrt(),
        n,
    }
}
