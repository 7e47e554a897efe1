//! The two filmed beads' displacement traces: the virtual camera's input and the edge
//! extraction's output (paper eqs. 1-2).

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a [`DisplacementTraces`] could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TraceError {
    /// The three arrays have different lengths.
    #[error("trace arrays differ in length: time {time}, u_left {u_left}, u_right {u_right}")]
    LengthMismatch {
        /// Length of `time_s`.
        time: usize,
        /// Length of `u_left`.
        u_left: usize,
        /// Length of `u_right`.
        u_right: usize,
    },
    /// No samples at all.
    #[error("a trace needs at least one sample")]
    Empty,
    /// A value is NaN or infinite.
    #[error("{field}[{index}] = {value} is not finite")]
    NotFinite {
        /// Which array.
        field: &'static str,
        /// Index of the sample.
        index: usize,
        /// The value.
        value: f64,
    },
    /// Times do not strictly increase.
    #[error("time_s must increase strictly: time_s[{index}] = {value} follows {previous}")]
    NotIncreasing {
        /// Index of the offending sample.
        index: usize,
        /// Its time in seconds.
        value: f64,
        /// The previous time in seconds.
        previous: f64,
    },
}

/// Displacements of the two beads seen at one interface, sampled in time.
///
/// `u_left` is bead n (its right edge is the rising edge `x_r`), `u_right` is bead
/// n+1 (its left edge is the falling edge `x_f`); both in metres, positive toward
/// the wall (+x), as in eq. 1-2 of the paper. The same type is the input of the
/// virtual camera and the output of the edge extraction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisplacementTraces {
    /// Sample times in seconds, strictly increasing.
    pub time_s: Vec<f64>,
    /// Displacement of bead n (left), metres.
    pub u_left: Vec<f64>,
    /// Displacement of bead n+1 (right), metres.
    pub u_right: Vec<f64>,
}

impl DisplacementTraces {
    /// Builds a trace set, checking equal lengths, finiteness and strictly
    /// increasing times.
    pub fn new(time_s: Vec<f64>, u_left: Vec<f64>, u_right: Vec<f64>) -> Result<Self, TraceError> {
        let traces = Self {
            time_s,
            u_left,
            u_right,
        };
        traces.validate()?;
        Ok(traces)
    }

    /// Checks the invariants that [`DisplacementTraces::new`] enforces (the fields
    /// are public, so a hand-built or deserialized value may break them).
    pub fn validate(&self) -> Result<(), TraceError> {
        let (n, nl, nr) = (self.time_s.len(), self.u_left.len(), self.u_right.len());
        if n != nl || n != nr {
            return Err(TraceError::LengthMismatch {
                time: n,
                u_left: nl,
                u_right: nr,
            });
        }
        if n == 0 {
            return Err(TraceError::Empty);
        }
        for (field, values) in [
            ("time_s", &self.time_s),
            ("u_left", &self.u_left),
            ("u_right", &self.u_right),
        ] {
            if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(TraceError::NotFinite {
                    field,
                    index,
                    value,
                });
            }
        }
        for (index, w) in self.time_s.windows(2).enumerate() {
            if w[1] <= w[0] {
                return Err(TraceError::NotIncreasing {
                    index: index + 1,
                    value: w[1],
                    previous: w[0],
                });
            }
        }
        Ok(())
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Both displacements at time `t` (seconds) by linear interpolation, held at
    /// the first / last sample outside the sampled span (the beads are at rest
    /// before the recording starts and the trace is taken to end at rest).
    ///
    /// Requires a valid trace set (see [`DisplacementTraces::validate`]).
    pub fn sample(&self, t: f64) -> (f64, f64) {
        let n = self.time_s.len();
        if n == 0 {
            return (0.0, 0.0);
        }
        if t <= self.time_s[0] {
            return (self.u_left[0], self.u_right[0]);
        }
        if t >= self.time_s[n - 1] {
            return (self.u_left[n - 1], self.u_right[n - 1]);
        }
        // First index with time > t; 1 <= hi <= n - 1 here.
        let hi = self.time_s.partition_point(|&x| x <= t);
        let lo = hi - 1;
        let (t0, t1) = (self.time_s[lo], self.time_s[hi]);
        let f = (t - t0) / (t1 - t0);
        (
            self.u_left[lo] + f * (self.u_left[hi] - self.u_left[lo]),
            self.u_right[lo] + f * (self.u_right[hi] - self.u_right[lo]),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    #[test]
    fn traces_should_refuse_non_increasing_time_and_interpolate_linearly() {
        assert!(matches!(
            DisplacementTraces::new(vec![0.0, 0.0], vec![0.0; 2], vec![0.0; 2]),
            Err(TraceError::NotIncreasing { index: 1, .. })
        ));
        assert!(matches!(
            DisplacementTraces::new(vec![0.0], vec![0.0; 2], vec![0.0]),
            Err(TraceError::LengthMismatch { .. })
        ));
        assert!(matches!(
            DisplacementTraces::new(vec![0.0, 1.0], vec![0.0, f64::NAN], vec![0.0; 2]),
            Err(TraceError::NotFinite {
                field: "u_left",
                index: 1,
                ..
            })
        ));
        let tr = DisplacementTraces::new(
            vec![0.0, 1.0, 2.0],
            vec![0.0, 2.0, 2.0],
            vec![1.0, 0.0, 0.0],
        )
        .expect("valid traces");
        let (l, r) = tr.sample(0.25);
        assert_abs_diff_eq!(l, 0.5, epsilon = 1e-15);
        assert_abs_diff_eq!(r, 0.75, epsilon = 1e-15);
        assert_eq!(tr.sample(-1.0), (0.0, 1.0));
        assert_eq!(tr.sample(5.0), (2.0, 0.0));
    }
}
