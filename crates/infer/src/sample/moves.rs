//! Proposal kernels of the affine-invariant ensemble sampler.
//!
//! Each kernel proposes a new position for one walker `x_k` of the active half-ensemble from
//! the walkers of the complementary half (`complement`, which does not change while the active
//! half is updated: Foreman-Mackey et al. 2013, Algorithm 3) and returns the log of the
//! Hastings-type factor that enters the acceptance probability.
//! All random numbers are drawn from the given RNG, sequentially, in a fixed order.

use rand::Rng;
use rand_distr::StandardNormal;

use super::config::Move;

/// Picks one move of the mixture with probability proportional to its weight; in warmup
/// only among the moves [`Move::used_in_warmup`] (the validated configuration has one).
/// A single candidate consumes no random number.
pub(crate) fn choose_move<'m, R: Rng + ?Sized>(
    moves: &'m [Move],
    rng: &mut R,
    warmup: bool,
) -> &'m Move {
    let usable = |m: &&Move| !warmup || m.used_in_warmup();
    let candidates = moves.iter().filter(usable).count();
    let last = moves
        .iter()
        .rfind(usable)
        .unwrap_or(&moves[moves.len() - 1]);
    if candidates <= 1 {
        return last;
    }
    let total: f64 = moves.iter().filter(usable).map(Move::weight).sum();
    let u = rng.random::<f64>() * total;
    let mut cumulative = 0.0;
    for m in moves.iter().filter(usable) {
        cumulative += m.weight();
        if u < cumulative {
            return m;
        }
    }
    // Only reachable through rounding when u is within an ulp of `total`.
    last
}

/// Writes a proposal for walker `x` into `out` and returns the log acceptance factor
/// (`(d-1) ln z` for the stretch move, 0 for the symmetric DE move).
///
/// `complement` holds the other half's positions, `dim` values per walker. The
/// independence move's proposals are drawn by its fitted proposal
/// ([`super::independence::FittedProposal::propose`]), not here.
pub(crate) fn propose<R: Rng + ?Sized>(
    mv: &Move,
    rng: &mut R,
    x: &[f64],
    complement: &[f64],
    out: &mut [f64],
) -> f64 {
    let dim = x.len();
    let n_complement = complement.len() / dim;
    match *mv {
        Move::Stretch { a, .. } => {
            // Goodman & Weare 2010, Eq. 9: z = ((a - 1) u + 1)^2 / a has density
            // proportional to 1/sqrt(z) on [1/a, a].
            let j = rng.random_range(0..n_complement);
            let u = rng.random::<f64>();
            let z = ((a - 1.0) * u + 1.0).powi(2) / a;
            let xj = &complement[j * dim..(j + 1) * dim];
            for ((o, &xk), &xjv) in out.iter_mut().zip(x).zip(xj) {
                *o = xjv + z * (xk - xjv);
            }
            // Goodman & Weare 2010, Eq. 7: acceptance min(1, z^(d-1) p(y)/p(x)).
            (dim as f64 - 1.0) * z.ln()
        }
        Move::DifferentialEvolution { gamma0, sigma, .. } => {
            // emcee DEMove: a random ordered pair of distinct complement walkers.
            let i1 = rng.random_range(0..n_complement);
            let mut i2 = rng.random_range(0..n_complement - 1);
            if i2 >= i1 {
                i2 += 1;
            }
            let g0 = gamma0.unwrap_or_else(|| 2.38 / (2.0 * dim as f64).sqrt());
            let normal: f64 = rng.sample(StandardNormal);
            let gamma = g0 * (1.0 + sigma * normal);
            let xa = &complement[i1 * dim..(i1 + 1) * dim];
            let xb = &complement[i2 * dim..(i2 + 1) * dim];
            for (((o, &xk), &a), &b) in out.iter_mut().zip(x).zip(xa).zip(xb) {
                *o = xk + gamma * (a - b);
            }
            0.0
        }
        Move::Independence { .. } => {
            unreachable!("independence proposals are drawn by FittedProposal::propose")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn stretch_factor_should_lie_between_one_over_a_and_a() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let x = [1.0, 2.0, 3.0];
        let comp = [0.0, 0.0, 0.0, 5.0, 5.0, 5.0];
        let mut out = [0.0; 3];
        for _ in 0..1000 {
            let lf = propose(&Move::stretch(2.0), &mut rng, &x, &comp, &mut out);
            let z = (lf / 2.0).exp();
            assert!((0.5 - 1e-12..=2.0 + 1e-12).contains(&z));
        }
    }

    #[test]
    fn stretch_z_should_have_mean_of_g() {
        // E[z] for g(z) ∝ 1/sqrt(z) on [1/a, a] is (a^3 - a^-3... ) -> compute exactly:
        // normaliser 2(sqrt(a) - 1/sqrt(a)), E[z] = (2/3)(a^1.5 - a^-1.5) / normaliser.
        let a: f64 = 2.0;
        let expected =
            (2.0 / 3.0) * (a.powf(1.5) - a.powf(-1.5)) / (2.0 * (a.sqrt() - 1.0 / a.sqrt()));
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let x = [1.0, 0.0];
        let comp = [0.0, 0.0];
        let mut out = [0.0; 2];
        let n = 200_000;
        let mut sum = 0.0;
        for _ in 0..n {
            propose(&Move::stretch(a), &mut rng, &x, &comp, &mut out);
            sum += out[0]; // y = 0 + z (1 - 0) = z
        }
        let mean = sum / n as f64;
        // sd of z is below 0.5, so the MC error is below 0.5/sqrt(n) ≈ 0.0011.
        assert!((mean - expected).abs() < 0.005, "{mean} vs {expected}");
    }

    #[test]
    fn de_should_use_two_distinct_complement_walkers() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x = [0.0];
        let comp = [0.0, 1.0];
        let mut out = [0.0];
        let g0 = 2.38 / 2f64.sqrt();
        for _ in 0..100 {
            propose(
                &Move::differential_evolution(),
                &mut rng,
                &x,
                &comp,
                &mut out,
            );
            assert!((out[0].abs() - g0).abs() < 1e-3, "{}", out[0]);
        }
    }

    #[test]
    fn mixture_should_pick_moves_by_weight() {
        let moves = [
            Move::stretch(2.0).with_weight(3.0),
            Move::differential_evolution(),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let n = 40_000;
        let stretch = (0..n)
            .filter(|_| matches!(choose_move(&moves, &mut rng, false), Move::Stretch { .. }))
            .count();
        let p = stretch as f64 / n as f64;
        assert!((p - 0.75).abs() < 4.0 * (0.75f64 * 0.25 / n as f64).sqrt());
    }

    #[test]
    fn warmup_never_picks_the_independence_move_and_sampling_picks_it_by_weight() {
        let moves = [
            Move::independence().with_weight(3.0),
            Move::differential_evolution(),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..1000 {
            assert!(choose_move(&moves, &mut rng, true).used_in_warmup());
        }
        let n = 40_000;
        let independence = (0..n)
            .filter(|_| !choose_move(&moves, &mut rng, false).used_in_warmup())
            .count();
        let p = independence as f64 / n as f64;
        assert!((p - 0.75).abs() < 4.0 * (0.75f64 * 0.25 / n as f64).sqrt());
    }
}
