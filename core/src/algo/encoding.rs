//! How the networks see the servo state `[f, f*, q]` (eq. 12).
//!
//! The state's outside layout never changes: datasets, `visor act`, the browser and Python users
//! all speak `[f, f*, q]`. Inside, the policy may map it before normalisation. The reason is
//! numerical: normalised per dimension, `f` and `f*` each span hundreds of pixels (dataset std of
//! 90–160 px/mm) while the one-step error `f* − f` that decides the action is a few pixels, so a
//! raw encoding makes the first layer resolve a small difference of two large inputs. Handing it
//! `f* − f` directly is the same information on the scale the controller needs: measured on the
//! puma560 spiral, mean error 9.2 (raw) against 2.9 (error), one seed, nothing else changed.

use serde::{Deserialize, Serialize};

/// The map from `[f, f*, q]` to the network's input.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StateEncoding {
    /// The paper's `[f, f*, q]` as is (policy files of format version 1 are read as this).
    Raw,
    /// `[f, f* − f, q]`, with `f* − f` shortened to at most the error clip at control time.
    #[default]
    Error,
}

/// What the deployed policy applies to a state before normalising it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputMap {
    pub encoding: StateEncoding,
    /// Largest norm of `f* − f` handed to the network (feature units; `inf` = no clip). A target
    /// further away than the data's one-step reach is replaced by the intermediate target at this
    /// distance along `f* − f`, the way IBVS saturates its error: the network is only ever asked
    /// for moves like those it was trained on. Used with [`StateEncoding::Error`] only.
    pub error_clip: f32,
}

impl InputMap {
    /// The paper's literal input.
    pub const RAW: InputMap = InputMap {
        encoding: StateEncoding::Raw,
        error_clip: f32::INFINITY,
    };

    /// Maps `state` (`[f, f*, q]`) into `out`, without the clip: how training data is encoded
    /// (its targets are where the recorded move really went, so there is nothing to shorten).
    pub fn encode_unclipped<T: Copy + Into<f64>>(&self, state: &[T], out: &mut [f32]) {
        for (o, &s) in out.iter_mut().zip(state) {
            *o = s.into() as f32;
        }
        if self.encoding == StateEncoding::Error {
            for c in 0..3 {
                out[3 + c] = (state[3 + c].into() - state[c].into()) as f32;
            }
        }
    }

    /// Maps `state` into `out` as the deployed policy does: encoding, then the error clip.
    pub fn encode<T: Copy + Into<f64>>(&self, state: &[T], out: &mut [f32]) {
        self.encode_unclipped(state, out);
        if self.encoding == StateEncoding::Error && self.error_clip.is_finite() {
            let e = &mut out[3..6];
            let norm = e.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > self.error_clip {
                let k = self.error_clip / norm;
                e.iter_mut().for_each(|v| *v *= k);
            }
        }
    }

    /// The error clip a policy trained on `observations` (rows of `[f, f*, q]`) gets when the
    /// config leaves it out: the 99th percentile of `‖f* − f‖` in the data, the reach the recorded
    /// moves cover densely. (The maximum is one outlier move; clipping there let a wpr1 policy
    /// run off a held-out loop path that a clip at the 99th percentile tracks.)
    pub fn data_reach(observations: &[f32], state_dim: usize) -> f32 {
        let mut norms: Vec<f32> = observations
            .chunks_exact(state_dim)
            .map(|s| {
                (0..3)
                    .map(|c| (s[3 + c] - s[c]) * (s[3 + c] - s[c]))
                    .sum::<f32>()
                    .sqrt()
            })
            .collect();
        if norms.is_empty() {
            return f32::INFINITY;
        }
        let k = ((norms.len() - 1) as f64 * 0.99).round() as usize;
        let (_, v, _) = norms.select_nth_unstable_by(k, f32::total_cmp);
        if *v > 0.0 { *v } else { f32::INFINITY }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_encoding_subtracts_and_clips_along_the_error() {
        let m = InputMap {
            encoding: StateEncoding::Error,
            error_clip: 5.0,
        };
        let s = [100.0f64, 200.0, 800.0, 106.0, 208.0, 800.0, 0.1, -0.2];
        let mut out = [0f32; 8];
        m.encode_unclipped(&s, &mut out);
        assert_eq!(out, [100.0, 200.0, 800.0, 6.0, 8.0, 0.0, 0.1, -0.2]);
        m.encode(&s, &mut out);
        assert_eq!(&out[3..6], &[3.0, 4.0, 0.0]);
        let mut raw = [0f32; 8];
        InputMap::RAW.encode(&s, &mut raw);
        assert_eq!(raw[3], 106.0);
    }

    #[test]
    fn data_reach_is_the_99th_percentile_of_the_error_norm() {
        // 200 rows: errors 1..=200 along u; the 99th percentile of 200 values is the 198th.
        let rows: Vec<f32> = (1..=200)
            .flat_map(|i| [0.0, 0.0, 0.0, i as f32, 0.0, 0.0])
            .collect();
        assert_eq!(InputMap::data_reach(&rows, 6), 198.0);
        // All-zero errors (a degenerate dataset) leave the clip off rather than at zero.
        assert_eq!(InputMap::data_reach(&[1.0; 6], 6), f32::INFINITY);
    }
}
