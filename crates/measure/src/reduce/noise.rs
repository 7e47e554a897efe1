//! The camera's noise as the bootstrap draws it: each filmed bead's sd, the correlation
//! of neighbouring beads' errors, the reference the traces are measured from, and
//! common random numbers keyed by frame.
//!
//! **Correlated beads.** Two beads filmed in the same images are located by one edge
//! model across the narrow gap between them (shared intensity levels), so their position
//! errors can be correlated (docs/model.md, "What a recording is"): an independent renderer's
//! edge fit gave r = -0.36 on a brass chain. A contact's relative approach
//! `u_k - u_{k+1}` then has the noise variance `s_k^2 + s_{k+1}^2 - 2 r s_k s_{k+1}`, not
//! the sum. [`NoiseModel::estimate`] measures `r` for every pair of neighbouring filmed
//! beads from their second differences (of the data, or of the data minus the model in a
//! calibration on a model): the Pearson correlation over the frames where both lie
//! within [`TRIM_SIGMAS`] robust sds (1.4826 MAD) of zero, so the frames where a pulse
//! curves both traces (a few percent of a record) do not decide it; trimming a normal
//! pair at 4 sds changes its correlation by less than 1e-3. Second differences of white
//! noise whose beads correlate by `r` at one frame correlate by `r` too (a linear map
//! applied to both); their own autocorrelation (-2/3 and 1/6 at lags 1 and 2) makes the
//! estimate's sd about `sqrt(1.94 / frames)`, 0.044 on 1,000 frames. (The
//! Gnanadesikan-Kettenring estimator on the MAD scale, tried first, has 2.7 times that
//! variance: on PTFE's 47 beads its estimates spread from -0.18 to +0.20 about 0.)
//! Only neighbours are modelled (beads further apart share no edge); the correlation
//! matrix is then tridiagonal and its Cholesky factor bidiagonal, computed by the
//! recurrence `l_i = r_{i-1,i} / d_{i-1}`, `d_i = sqrt(1 - l_i^2)`. A set of estimates
//! that is not positive definite (`d_i^2` below [`MIN_PIVOT`]) is shrunk toward zero by
//! [`SHRINK_STEP`] until it is.
//!
//! **Reference.** Displacements measured by eq. 1 are positions minus the mean of the
//! first `m` frames (the reference), so every sample of a bead carries the reference's
//! noise with the opposite sign, and the first `m` samples sum to zero exactly. Traces of
//! absolute positions, or displacements with white noise added to a true motion, carry
//! no such offset, and drawing one for them makes every displacement-based sigma too
//! large (PTFE peak forces at 0.5 um of white noise: fitted errors scattering by 0.67 to
//! 0.83 of their sd). [`detect_reference_frames`] reads `m` from the traces themselves:
//! the smallest `m` up to [`MAX_REFERENCE_FRAMES`] whose first `m` samples sum to within
//! [`REFERENCE_TOLERANCE`] `s sqrt(m)` of zero (white noise of sd `s` sums to within it
//! with probability 8e-6 for each `m`; six significant digits of a value of a few `s`
//! round by less than 1e-6 `s`), else 0 (no reference offset).
//!
//! **Common random numbers.** Replica `j`'s noise on bead `b` at frame `k` (the frame's
//! index on the recording's grid, `round(t / dt)`, pre-trigger frames negative) is a
//! standard normal drawn from its own place of the ChaCha8 stream keyed by `(seed,
//! source, j, b)`: the word position is fixed by `k` (Box-Muller on two 64-bit words per
//! pair of frames). A frame keeps its draws whatever the record's length, first frame or
//! column order, so extending or cutting a record changes the replicas only at the
//! frames it adds or removes, and the bootstrap's Monte Carlo error does not move an
//! observation whose samples did not change.

use rand::{RngCore, SeedableRng};

/// Smallest squared pivot `d_i^2` of the neighbour correlations' Cholesky factor; below
/// it the estimates are shrunk ([`SHRINK_STEP`]).
pub const MIN_PIVOT: f64 = 0.05;

/// Factor applied to every neighbour correlation while the matrix is not positive
/// definite enough ([`MIN_PIVOT`]).
pub const SHRINK_STEP: f64 = 0.9;

/// Second differences beyond this many robust sds of zero, in either bead, are left out
/// of a correlation (module docs).
pub const TRIM_SIGMAS: f64 = 4.0;

/// Largest reference length [`detect_reference_frames`] considers.
pub const MAX_REFERENCE_FRAMES: usize = 256;

/// Tolerance of [`detect_reference_frames`], in units of `s sqrt(m)`.
pub const REFERENCE_TOLERANCE: f64 = 1e-5;

/// Frames are indexed from this offset in the random stream, so pre-trigger frames
/// (negative indices) have a place too.
const FRAME_OFFSET: i64 = 1 << 40;

/// The noise of one record's filmed beads.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseModel {
    /// Noise sd of each bead (index `bead - 1`), m; 0 where the bead is not filmed.
    pub sd: Vec<f64>,
    /// Correlation of bead `i + 1`'s error with bead `i + 2`'s (index `i`), after any
    /// shrinking; 0 where either is not filmed.
    pub next: Vec<f64>,
    /// Reference frames of each bead's trace (index `bead - 1`): its displacements are
    /// measured from the mean of its first this many samples (0: no reference offset).
    pub reference: Vec<usize>,
    /// Cholesky factor: bead `i`'s error is `sd_i (lower_i z_{i-1} + diag_i z_i)`.
    lower: Vec<f64>,
    diag: Vec<f64>,
}

impl NoiseModel {
    /// The noise of `series` (index `bead - 1`, `None` where not filmed): each bead's sd
    /// from `sd_of` (the second-difference estimate or a stated one), each neighbouring
    /// pair's correlation from the second differences of `residual` (the data, or the
    /// data minus a model), and each bead's reference from `series` itself
    /// ([`detect_reference_frames`]) unless `reference` states it.
    pub fn estimate(
        series: &[Option<Vec<f64>>],
        residual: &[Option<Vec<f64>>],
        sd_of: impl Fn(usize) -> f64,
        reference: Option<usize>,
    ) -> NoiseModel {
        let n = series.len();
        let sd: Vec<f64> = (0..n)
            .map(|i| {
                if series[i].is_some() {
                    sd_of(i + 1)
                } else {
                    0.0
                }
            })
            .collect();
        let raw: Vec<f64> = (0..n.saturating_sub(1))
            .map(|i| match (&residual[i], &residual[i + 1]) {
                (Some(a), Some(b)) if sd[i] > 0.0 && sd[i + 1] > 0.0 => {
                    robust_correlation(&second_differences(a), &second_differences(b))
                }
                _ => 0.0,
            })
            .collect();
        let reference = (0..n)
            .map(|i| match (&series[i], reference) {
                (Some(_), Some(m)) => m,
                (Some(s), None) => detect_reference_frames(s, sd[i]),
                (None, _) => 0,
            })
            .collect();
        let mut model = NoiseModel {
            sd,
            next: raw,
            reference,
            lower: Vec::new(),
            diag: Vec::new(),
        };
        model.factor();
        model
    }

    /// The Cholesky factor of the tridiagonal correlation matrix, shrinking the
    /// correlations until every squared pivot is at least [`MIN_PIVOT`].
    fn factor(&mut self) {
        let n = self.sd.len();
        loop {
            let mut lower = vec![0.0; n];
            let mut diag = vec![1.0; n];
            let mut ok = true;
            for i in 1..n {
                let r = self.next[i - 1];
                if r == 0.0 {
                    continue;
                }
                let l = r / diag[i - 1];
                let d2 = 1.0 - l * l;
                if d2 < MIN_PIVOT {
                    ok = false;
                    break;
                }
                lower[i] = l;
                diag[i] = d2.sqrt();
            }
            if ok {
                self.lower = lower;
                self.diag = diag;
                return;
            }
            for r in &mut self.next {
                *r *= SHRINK_STEP;
            }
        }
    }

    /// Noise sd of contact `k`'s relative approach (0-based: beads `k + 1` and `k + 2`;
    /// the wall contact, `k = n - 1`, bead `n` alone), m.
    pub fn approach_sd(&self, k: usize) -> f64 {
        let n = self.sd.len();
        if k + 1 < n {
            let (a, b) = (self.sd[k], self.sd[k + 1]);
            (a * a + b * b - 2.0 * self.next[k] * a * b).max(0.0).sqrt()
        } else {
            self.sd.get(k).copied().unwrap_or(0.0)
        }
    }

    /// Replica `replica`'s noise on every filmed bead of a record whose first sample is
    /// frame `first_frame` (module docs), each bead's reference offset included; `len`
    /// samples per bead, `None` where not filmed. `source` separates independent
    /// bootstraps of one record (the model's and the data's).
    pub fn draw(
        &self,
        seed: u64,
        source: u64,
        replica: u64,
        first_frame: i64,
        len: usize,
    ) -> Vec<Option<Vec<f64>>> {
        let n = self.sd.len();
        let z: Vec<Option<Vec<f64>>> = (0..n)
            .map(|i| {
                (self.sd[i] > 0.0)
                    .then(|| standard_normals(seed, source, replica, i as u64, first_frame, len))
            })
            .collect();
        (0..n)
            .map(|i| {
                let zi = z[i].as_ref()?;
                let mut e: Vec<f64> = match (i > 0 && self.lower[i] != 0.0, i.checked_sub(1)) {
                    (true, Some(p)) => match &z[p] {
                        Some(zp) => zi
                            .iter()
                            .zip(zp)
                            .map(|(a, b)| self.sd[i] * (self.diag[i] * a + self.lower[i] * b))
                            .collect(),
                        None => zi.iter().map(|a| self.sd[i] * a).collect(),
                    },
                    _ => zi.iter().map(|a| self.sd[i] * self.diag[i] * a).collect(),
                };
                // The reference's noise, common to every sample (eq. 1).
                let m = self.reference[i].min(e.len());
                if m > 0 {
                    let offset = e[..m].iter().sum::<f64>() / m as f64;
                    for x in &mut e {
                        *x -= offset;
                    }
                }
                Some(e)
            })
            .collect()
    }
}

/// `len` standard normals for frames `first_frame..first_frame + len` of one
/// `(seed, source, replica, bead)` stream (module docs, "Common random numbers"): frame
/// pair `p = (k + offset) / 2` takes words `4p..4p + 4` of the ChaCha8 stream, two
/// uniforms for one Box-Muller transform (Box & Muller 1958), whose cosine and sine go
/// to the pair's even and odd frame.
pub fn standard_normals(
    seed: u64,
    source: u64,
    replica: u64,
    bead: u64,
    first_frame: i64,
    len: usize,
) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(mix(mix(mix(source) ^ replica) ^ bead));
    let start = first_frame.saturating_add(FRAME_OFFSET).max(0) as u128;
    rng.set_word_pos(4 * (start / 2));
    let mut out = Vec::with_capacity(len);
    let mut k = start;
    let uniform = |rng: &mut rand_chacha::ChaCha8Rng| {
        // (0, 1]: 53 random bits, never 0 (ln below).
        ((rng.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    };
    while out.len() < len {
        let u1 = uniform(&mut rng);
        let u2 = uniform(&mut rng);
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        if k % 2 == 0 {
            out.push(r * c);
            k += 1;
            if out.len() == len {
                break;
            }
        }
        out.push(r * s);
        k += 1;
    }
    out
}

/// SplitMix64's finalizer (Steele, Lea & Flood 2014): nearby keys give unrelated streams.
fn mix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn second_differences(u: &[f64]) -> Vec<f64> {
    u.windows(3).map(|w| w[0] - 2.0 * w[1] + w[2]).collect()
}

fn median_abs(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return 0.0;
    }
    for x in &mut v {
        *x = x.abs();
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    *m
}

/// The trimmed Pearson correlation of `a` and `b` about zero (module docs): over the
/// samples where both lie within [`TRIM_SIGMAS`] robust sds of zero; 0 when either has
/// no spread or fewer than 10 samples remain. Both are centred on zero (second
/// differences).
pub fn robust_correlation(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (sa, sb) = (
        1.4826 * median_abs(a[..len].to_vec()),
        1.4826 * median_abs(b[..len].to_vec()),
    );
    if !(sa > 0.0 && sb > 0.0) {
        return 0.0;
    }
    let (mut xy, mut xx, mut yy, mut count) = (0.0, 0.0, 0.0, 0usize);
    for j in 0..len {
        let (x, y) = (a[j] / sa, b[j] / sb);
        if x.abs() <= TRIM_SIGMAS && y.abs() <= TRIM_SIGMAS {
            xy += x * y;
            xx += x * x;
            yy += y * y;
            count += 1;
        }
    }
    if count < 10 || !(xx > 0.0 && yy > 0.0) {
        return 0.0;
    }
    (xy / (xx * yy).sqrt()).clamp(-1.0, 1.0)
}

/// The reference length of a trace of noise sd `sd` (module docs, "Reference"): the
/// smallest `m` whose first `m` samples sum to within [`REFERENCE_TOLERANCE`]`
/// sd sqrt(m)` of zero, else 0. A trace without noise has no reference noise either: 0.
pub fn detect_reference_frames(u: &[f64], sd: f64) -> usize {
    if sd.is_nan() || sd <= 0.0 {
        return 0;
    }
    let mut sum = 0.0;
    for (j, x) in u.iter().take(MAX_REFERENCE_FRAMES).enumerate() {
        sum += x;
        let m = (j + 1) as f64;
        if sum.abs() <= REFERENCE_TOLERANCE * sd * m.sqrt() {
            return j + 1;
        }
    }
    0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_keeps_its_draw_whatever_the_record_start_and_length() {
        let long = standard_normals(7, 0, 3, 12, -20, 200);
        let late = standard_normals(7, 0, 3, 12, -7, 50);
        assert_eq!(&long[13..63], &late[..]);
        let odd = standard_normals(7, 0, 3, 12, -19, 10);
        assert_eq!(&long[1..11], &odd[..]);
        // Another replica, bead or source is another stream.
        assert_ne!(standard_normals(7, 0, 4, 12, -20, 5), long[..5].to_vec());
        assert_ne!(standard_normals(7, 0, 3, 13, -20, 5), long[..5].to_vec());
        assert_ne!(standard_normals(7, 1, 3, 12, -20, 5), long[..5].to_vec());
    }

    #[test]
    fn the_draws_are_standard_normal_and_uncorrelated_between_frames() {
        let z = standard_normals(1, 0, 0, 0, 0, 200_000);
        let n = z.len() as f64;
        let mean = z.iter().sum::<f64>() / n;
        let var = z.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let lag1 = z.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / n;
        let kurt = z.iter().map(|x| x.powi(4)).sum::<f64>() / n / (var * var);
        // 5-sigma bounds of each statistic's sampling error at n = 200,000.
        assert!(mean.abs() < 5.0 / n.sqrt(), "mean {mean}");
        assert!((var - 1.0).abs() < 5.0 * (2.0 / n).sqrt(), "var {var}");
        assert!(lag1.abs() < 5.0 / n.sqrt(), "lag-1 {lag1}");
        assert!(
            (kurt - 3.0).abs() < 5.0 * (96.0 / n).sqrt(),
            "kurtosis {kurt}"
        );
    }

    #[test]
    fn the_correlation_of_two_beads_noise_is_recovered_and_drawn() {
        // Two beads with r = -0.4 and a third independent: 4000 frames.
        let len = 4000;
        let r = -0.4;
        let z1 = standard_normals(11, 9, 0, 0, 0, len);
        let z2 = standard_normals(11, 9, 0, 1, 0, len);
        let z3 = standard_normals(11, 9, 0, 2, 0, len);
        let s = [2e-7, 3e-7, 1e-7];
        let b1: Vec<f64> = z1.iter().map(|a| s[0] * a).collect();
        let b2: Vec<f64> = z1
            .iter()
            .zip(&z2)
            .map(|(a, b)| s[1] * (r * a + (1.0 - r * r).sqrt() * b))
            .collect();
        let b3: Vec<f64> = z3.iter().map(|a| s[2] * a).collect();
        let series = vec![Some(b1), Some(b2), Some(b3)];
        let m = NoiseModel::estimate(&series, &series, |b| s[b - 1], Some(0));
        // The estimate's sd is about sqrt(1.94 (1 - r^2)^2 / n): 0.019 at r = -0.4 and
        // 0.022 at r = 0 on 4000 frames; the bounds are 5 of them.
        assert!((m.next[0] - r).abs() < 0.1, "r12 {}", m.next[0]);
        assert!(m.next[1].abs() < 0.11, "r23 {}", m.next[1]);
        let want = (s[0] * s[0] + s[1] * s[1] - 2.0 * m.next[0] * s[0] * s[1]).sqrt();
        assert!((m.approach_sd(0) - want).abs() < 1e-15);
        // The drawn replicas have those sds and that correlation.
        let draws: Vec<(f64, f64)> = (0..4000)
            .map(|j| {
                let e = m.draw(5, 0, j, 0, 1);
                (e[0].as_ref().unwrap()[0], e[1].as_ref().unwrap()[0])
            })
            .collect();
        let n = draws.len() as f64;
        let v1 = draws.iter().map(|d| d.0 * d.0).sum::<f64>() / n;
        let v2 = draws.iter().map(|d| d.1 * d.1).sum::<f64>() / n;
        let c = draws.iter().map(|d| d.0 * d.1).sum::<f64>() / n / (v1 * v2).sqrt();
        assert!((v1.sqrt() / s[0] - 1.0).abs() < 0.06);
        assert!((v2.sqrt() / s[1] - 1.0).abs() < 0.06);
        assert!((c - m.next[0]).abs() < 0.07, "drawn r {c}");
    }

    #[test]
    fn correlations_that_are_not_positive_definite_are_shrunk() {
        let series = vec![Some(vec![0.0; 3]); 3];
        let mut m = NoiseModel::estimate(&series, &series, |_| 1.0, Some(0));
        m.next = vec![0.9, 0.9];
        m.factor();
        // [[1, r, 0], [r, 1, r], [0, r, 1]] is positive definite for |r| < 1/sqrt(2).
        assert!(m.next[0] < std::f64::consts::FRAC_1_SQRT_2, "{}", m.next[0]);
        assert!(m.diag.iter().all(|d| d * d >= MIN_PIVOT - 1e-12));
    }

    #[test]
    fn the_reference_is_read_from_the_traces() {
        let z = standard_normals(3, 0, 0, 0, 0, 500);
        let sd = 1e-7;
        let x: Vec<f64> = z.iter().map(|a| 5e-3 + sd * a).collect();
        for m in [1usize, 4, 20] {
            let mean = x[..m].iter().sum::<f64>() / m as f64;
            let u: Vec<f64> = x.iter().map(|v| v - mean).collect();
            assert_eq!(detect_reference_frames(&u, sd), m);
            // Written with six significant digits, as a lab's script might.
            let rounded: Vec<f64> = u
                .iter()
                .map(|v| format!("{v:.5e}").parse().unwrap())
                .collect();
            assert_eq!(detect_reference_frames(&rounded, sd), m);
        }
        // White noise about a true motion: no reference offset.
        let white: Vec<f64> = z.iter().map(|a| sd * a).collect();
        assert_eq!(detect_reference_frames(&white, sd), 0);
        assert_eq!(detect_reference_frames(&[0.0; 10], 0.0), 0);
    }
}
