//! Adaptive Runge-Kutta-Nyström 6(4) pair for a system's momentum form
//! (`integrator = "rkn64"`).
//!
//! **The momentum form.** Where every velocity-dependent force is the time derivative of
//! a function of the displacements ([`MechanicalSystem::has_momentum_form`]), the motion
//! is `u'' = f(u) + d/dt H(u)`. Tsuji's damping force is one (docs/model.md, "Contact law"):
//! `c delta^(1/4) d(delta)/dt = d/dt (4/5 c delta^(5/4))`, and so is Kuwabara-Kono's,
//! `c delta^(1/2) delta' = d/dt (2/3 c delta^(3/2))`. Integrating twice from the step's
//! start `t` (Taylor's formula with integral remainder; `H0 = H(u(t))`),
//!
//! ```text
//! u(t + s) = u + s (v - H0) + int_0^s (s - r) f(u(t + r)) dr + int_0^s H(u(t + r)) dr
//! v(t + s) = v + int_0^s f(u(t + r)) dr + H(u(t + s)) - H0
//! ```
//!
//! in which no velocity enters a force: the first integral is a Nyström method's, the
//! second a quadrature of `H`, which is `C^1` in the state where a contact opens or closes
//! (`delta^(5/4)`), where the damping force itself (`delta^(1/4) delta'`) is not even
//! Lipschitz. That singularity is what limits the fixed-step RKN4 on the PTFE chain
//! (studies/integrator/README.md: 198 ns against 1.2 ns for RK4 on the momentum form, one
//! step per frame).
//!
//! **Stages.** The Nyström part is the 6(4) FSAL pair of Dormand & Prince, "Runge-Kutta-
//! Nyström triples", *Comput. Math. Appl.* 13 (1987) 937-949 (nodes
//! `c = 0, (209 - sqrt 8581)/900, (209 - sqrt 8581)/450, (209 + sqrt 8581)/450, 9/10, 1`;
//! coefficients [`C`], [`A`], [`B`], [`BP`], error weights [`BT`], [`BPT`]): with
//! `F_j = f(U_j)`, `H_j = H(U_j)` and `D0 = d/dt H` at the step's start (the system's
//! damping accelerations at `(u, v)`),
//!
//! ```text
//! U_i   = u + c_i h (v - H0) + h^2 sum_j<i A_ij F_j + h (h W_i0 D0 + sum_j<i W_ij H_j)
//! u_new = u + h (v - H0)     + h^2 sum_j<5 B_j  F_j + h (h W_50 D0 + sum_j<5 W_5j H_j)
//! v_new = v + h sum_j BP_j F_j + H(u_new) - H0,        F_5 = f(u_new) (FSAL)
//! ```
//!
//! The weights `W` ([`W`]) integrate `H` over `[0, c_i h]` exactly for the polynomial
//! through `H'(0) = D0` and the values at the earlier nodes (Hermite-Birkhoff quadrature;
//! `W_5`: over `[0, h]` on the five nodes before the last). Where `H = 0` the method is
//! Dormand & Prince's; the damping's share is integrated to the quadratures' order,
//! below the pair's: on a lightly damped chain the method keeps its accuracy at loose
//! tolerances, on a strongly damped one it needs tight ones (`beadfit bench`, rows
//! `*/rkn64_*`: on steel, alpha = 0.01, arrivals within 0.29 ns and peak forces within
//! 8.9e-6 of the converged solution at 5e-5 with 1,091 evaluations for the forward
//! model, against DOP853's 1,927 at 1e-6; on PTFE, alpha = 0.3, 9.4 ns at 1e-6, where
//! DOP853 needs fewer evaluations). Five evaluations of
//! `(f, H)` per step (four stages and the FSAL one), plus two of the damping (at the end
//! and, for the dissipated energy, at the middle).
//!
//! **Error estimate.** `err_u = h^2 sum BT_j F_j`, `err_v = h sum BPT_j F_j` (the pair's
//! fourth-order estimates), and for the displacements also the damping quadrature's,
//! `h (h WE_0 D0 + sum WE_j H_j)` ([`WE`]: the last row of [`W`] against a rule without
//! the least accurate stage), the larger of the two; weighted as in [`super::rk`]
//! (`atol * scale + rtol * max(|y|, |y_new|)`, max norm),
//! `h_new = h clamp(0.9 err^(-1/5), 0.2, 5)`, no growth right after a rejection. On one
//! step of the damped oscillator and of a nonlinear `u' = w + H(u)` the damping estimate
//! matches the local error (studies/integrator/rkn64_step_check.py); on the PTFE chain
//! the error it does not see is the coupling of the elastic and the damping terms
//! (studies/integrator/README.md), which is why the forward model's `auto` takes this
//! pair on lightly damped chains only ([`crate::simulate::resolve_integrator`]).
//!
//! **Dense output** from the same formula: with the Lagrange interpolant of `f` through
//! the six stages' `F_j` (nodes `c_j`, the last the step's end) and the interpolant of
//! `H` through `D0 = H'(0)` and the six `H_j`, both integrated exactly,
//!
//! ```text
//! u(t + theta h) = u + theta h (v - H0) + h^2 sum_j beta_j(theta) F_j
//!                  + h (h gamma_0(theta) D0 + sum_j gamma_j(theta) H_j) + theta^7 g
//! ```
//!
//! ([`BETA`], [`GAMMA`]; `v` from its derivative, [`BETA_PRIME`], [`GAMMA_PRIME`]), where
//! `g`, the polynomial's gap to `u_new` at `theta = 1` (of the order of the local
//! error), makes the output continuous. Its error is of seventh order in `h`, where the
//! quintic Hermite interpolant through `(u, v, u'')` at the ends is of sixth: on the PTFE
//! chain, whose steps reach several frames, that interpolant alone put arrivals 8 ns off
//! at 27 us steps, whatever the tolerance. **Dissipated energy**:
//! Simpson's rule on the dissipated power at the step's ends and middle (the middle from
//! the interpolant), so the energy balance `K + P + D = E0` (docs/model.md) stays a check.
//! Skipped (D passed as NaN) for an observer that does not read it
//! ([`super::Observer::needs_dissipation`]): one damping evaluation less per step.
//!
//! A system without a momentum form (a clipped law), or with internal state (the
//! standard linear solid), is refused, and so is a setup that asks for it there.

// The coefficients are quoted with all the digits of their closed forms.
#![allow(clippy::excessive_precision)]

use super::rk::RkSettings;
use super::rkn43::hermite_cubic;
use super::{IntegrateError, Integrator, IntegratorStats, MechanicalSystem, Observer, Problem};
use std::ops::ControlFlow;

/// Nodes `c_i`.
pub const C: [f64; 6] = [
    0.0,
    0.129_295_903_136_704_415_29,
    0.258_591_806_273_408_830_58,
    0.670_297_082_615_480_058_31,
    0.9,
    1.0,
];

/// Nyström matrix `A_ij` of the stages 1..4 (row i, `j < i`).
pub const A: [[f64; 4]; 5] = [
    [0.0; 4],
    [0.008_358_715_283_968_025, 0.0, 0.0, 0.0],
    [
        0.011_144_953_711_957_367,
        0.022_289_907_423_914_734,
        0.0,
        0.0,
    ],
    [
        0.145_474_742_801_091_8,
        -0.229_860_640_522_647_49,
        0.309_034_987_202_967_5,
        0.0,
    ],
    [
        -0.207_668_262_950_789_97,
        0.686_366_784_292_514_3,
        -0.199_549_277_872_349_25,
        0.125_850_756_530_624_89,
    ],
];

/// Displacement weights `B_j` (`B_1 = B_5 = 0`; the FSAL stage's row of `A`).
pub const B: [f64; 5] = [
    0.078_110_161_443_494_78,
    0.0,
    0.288_291_741_189_766_8,
    0.122_425_537_174_570_41,
    0.011_172_560_192_168_035,
];

/// Velocity weights `BP_j`.
pub const BP: [f64; 6] = [
    0.078_110_161_443_494_78,
    0.0,
    0.388_843_478_705_982_6,
    0.371_320_757_928_842_3,
    0.111_725_601_921_680_35,
    0.05,
];

/// Displacement error weights (fourth-order estimate).
pub const BT: [f64; 5] = [
    -0.980_749_098_926_923_5,
    2.406_751_371_924_452,
    -1.559_600_370_364_267,
    0.122_425_537_174_570_41,
    0.011_172_560_192_168_035,
];

/// Velocity error weights (fourth-order estimate).
pub const BPT: [f64; 6] = [
    0.023_504_273_504_273_504,
    0.0,
    -0.072_423_307_197_644_24,
    0.175_439_898_449_529_62,
    -0.276_520_864_756_158_9,
    0.15,
];

/// Quadrature weights of `int_0^{c_i} H` (row i = 1..4) and of `int_0^1 H` (row 5) on
/// `[0, 1]`: `W_i0` multiplies `h H'(0)`, `W_i(1+j)` the value at node `c_j` (module
/// docs); exact for polynomials of degree `i` (`5` for the last row).
pub const W: [[f64; 6]; 6] = [
    [0.0; 6],
    [
        0.008_358_715_283_968_025_328_2,
        0.129_295_903_136_704_415_29,
        0.0,
        0.0,
        0.0,
        0.0,
    ],
    [
        -0.011_144_953_711_957_367_104,
        -0.086_197_268_757_802_943_526,
        0.344_789_075_031_211_774_1,
        0.0,
        0.0,
        0.0,
    ],
    [
        0.569_440_050_265_383_058_98,
        7.672_806_466_860_783_357_1,
        -11.338_337_517_040_403_195,
        4.335_828_132_795_099_896_5,
        0.0,
        0.0,
    ],
    [
        -0.301_514_923_099_026_933_16,
        -4.195_744_355_384_947_795_3,
        6.718_993_933_960_145_530_5,
        -2.248_783_399_958_493_172_1,
        0.625_533_821_383_295_436_85,
        0.0,
    ],
    [
        0.052_760_803_545_668_534_748,
        0.880_300_327_551_297_577_26,
        -1.356_157_106_191_764_410_8,
        1.017_521_333_127_833_901_8,
        0.230_906_192_772_379_629_55,
        0.227_429_252_740_253_302_18,
    ],
];

/// Weights of the damping's error estimate (module docs, "Error estimate"): row 5 of
/// [`W`] minus the quadrature of `int_0^1 H` exact for degree 4 on `H'(0)` and the
/// values at `c_0, c_2, c_3, c_4`, without the least accurate stage `c_1` (its
/// displacement is exact to `O(h^3)` only, which enters `u_new` as `O(h^4)`). Entry 0
/// multiplies `h H'(0)`, entry `1 + j` the value at `c_j`.
pub const WE: [f64; 6] = [
    0.052_760_803_545_668_534_747_589 + 0.007_834_757_834_757_834_757_835,
    0.880_300_327_551_297_577_263_207 - 0.019_583_850_780_431_977_013_174,
    -1.356_157_106_191_764_410_770_753,
    1.017_521_333_127_833_901_771_681 - 0.482_199_500_875_108_821_449_417,
    0.230_906_192_772_379_629_551_483 - 0.284_075_911_327_905_191_519_347,
    0.227_429_252_740_253_302_184_382 - 0.214_140_737_016_554_010_018_062,
];

/// Dense output: `beta_j(theta) = int_0^theta (theta - x) L_j(x) dx` for the Lagrange
/// basis `L_j` on the nodes [`C`] (coefficients of `theta^0..theta^7`).
pub const BETA: [[f64; 8]; 6] = [
    [
        0.0,
        0.0,
        0.5,
        -2.5340470961978605,
        6.330737135522469,
        -7.942390701702481,
        4.888714585631745,
        -1.1804330139044097,
    ],
    [
        0.0,
        0.0,
        0.0,
        4.283979188634817,
        -16.000845345584743,
        23.382471024463197,
        -15.537052726872142,
        3.9230578650501986,
    ],
    [
        0.0,
        0.0,
        0.0,
        -1.9859371988705032,
        11.257467741489863,
        -19.140564613481416,
        13.746723415936286,
        -3.6372476169789434,
    ],
    [
        0.0,
        0.0,
        0.0,
        0.4435570717913821,
        -3.041117497447902,
        7.386773844472335,
        -6.744848131545344,
        2.1057627284652414,
    ],
    [
        0.0,
        0.0,
        0.0,
        -0.3654975001736612,
        2.5755094701847847,
        -6.612920636787575,
        6.713236056545392,
        -2.3298047048044213,
    ],
    [
        0.0,
        0.0,
        0.0,
        0.15794553481582577,
        -1.1217515041644712,
        2.926631083035936,
        -3.0667731996959358,
        1.1186647421723346,
    ],
];
/// Their derivatives `int_0^theta L_j`.
pub const BETA_PRIME: [[f64; 8]; 6] = [
    [
        0.0,
        1.0,
        -7.6021412885935815,
        25.322948542089875,
        -39.7119535085124,
        29.33228751379047,
        -8.263031097330868,
        0.0,
    ],
    [
        0.0,
        0.0,
        12.851937565904452,
        -64.00338138233897,
        116.91235512231599,
        -93.22231636123286,
        27.461405055351392,
        0.0,
    ],
    [
        0.0,
        0.0,
        -5.95781159661151,
        45.029870965959454,
        -95.70282306740707,
        82.48034049561771,
        -25.460733318852604,
        0.0,
    ],
    [
        0.0,
        0.0,
        1.3306712153741465,
        -12.164469989791607,
        36.93386922236168,
        -40.469088789272064,
        14.740339099256689,
        0.0,
    ],
    [
        0.0,
        0.0,
        -1.0964925005209838,
        10.302037880739139,
        -33.06460318393788,
        40.27941633927235,
        -16.30863293363095,
        0.0,
    ],
    [
        0.0,
        0.0,
        0.4738366044474773,
        -4.487006016657885,
        14.63315541517968,
        -18.400639198175615,
        7.8306531952063425,
        0.0,
    ],
];
/// Dense output: `gamma_j(theta) = int_0^theta M_j` for the basis `M_j` of the
/// polynomial through `p'(0)` (j = 0) and the values at the nodes [`C`] (j = 1..6).
pub const GAMMA: [[f64; 8]; 7] = [
    [
        0.0,
        0.0,
        0.5,
        -5.068094192395721,
        18.992211406567407,
        -31.769562806809923,
        24.443572928158726,
        -7.082598083426459,
    ],
    [
        0.0,
        1.0,
        0.0,
        -51.73378768689583,
        249.05099548261572,
        -453.70112275464294,
        363.38395889847664,
        -107.6858226410601,
    ],
    [
        0.0,
        0.0,
        0.0,
        66.26627889524651,
        -371.26107534900933,
        723.3785590171697,
        -600.833141265305,
        182.05021674518275,
    ],
    [
        0.0,
        0.0,
        0.0,
        -15.359629738389886,
        130.60121165928228,
        -296.07379892376196,
        265.7996711891538,
        -84.39356999115321,
    ],
    [
        0.0,
        0.0,
        0.0,
        1.323464127460126,
        -13.610908847677877,
        44.08059671481401,
        -50.31237869354241,
        18.84921879935937,
    ],
    [
        0.0,
        0.0,
        0.0,
        -0.8122166670525806,
        8.585031567282616,
        -29.390758385722556,
        37.29575586969662,
        -15.532031365362808,
    ],
    [
        0.0,
        0.0,
        0.0,
        0.31589106963165153,
        -3.3652545124934137,
        11.706524332143744,
        -15.333865998479679,
        6.7119884530340075,
    ],
];
/// Their derivatives `M_j(theta)`.
pub const GAMMA_PRIME: [[f64; 8]; 7] = [
    [
        0.0,
        1.0,
        -15.204282577187163,
        75.96884562626963,
        -158.8478140340496,
        146.66143756895235,
        -49.578186583985214,
        0.0,
    ],
    [
        1.0,
        0.0,
        -155.2013630606875,
        996.2039819304629,
        -2268.5056137732145,
        2180.30375339086,
        -753.8007584874207,
        0.0,
    ],
    [
        0.0,
        0.0,
        198.79883668573956,
        -1485.0443013960373,
        3616.8927950858483,
        -3604.99884759183,
        1274.3515172162793,
        0.0,
    ],
    [
        0.0,
        0.0,
        -46.07888921516965,
        522.4048466371291,
        -1480.36899461881,
        1594.798027134923,
        -590.7549899380725,
        0.0,
    ],
    [
        0.0,
        0.0,
        3.9703923823803775,
        -54.443635390711506,
        220.40298357407002,
        -301.8742721612545,
        131.9445315955156,
        0.0,
    ],
    [
        0.0,
        0.0,
        -2.4366500011577417,
        34.340126269130465,
        -146.9537919286128,
        223.77453521817972,
        -108.72421955753967,
        0.0,
    ],
    [
        0.0,
        0.0,
        0.9476732088949547,
        -13.461018049973655,
        58.53262166071872,
        -92.00319599087807,
        46.98391917123806,
        0.0,
    ],
];

/// Adaptive RKN 6(4) of the momentum form (module docs). Uses `rtol`, `atol`,
/// `initial_step`, `max_step` and `max_steps` of its [`RkSettings`]; the dense output is
/// always the Hermite interpolant.
#[derive(Debug, Clone, Copy, Default)]
pub struct Rkn64 {
    /// Settings.
    pub settings: RkSettings,
}

impl Rkn64 {
    /// An RKN 6(4) integrator with the given settings.
    pub fn new(settings: RkSettings) -> Self {
        Rkn64 { settings }
    }
}

/// Largest step growth factor per accepted step.
const MAX_GROWTH: f64 = 5.0;
/// Smallest step factor after a rejection.
const MIN_SHRINK: f64 = 0.2;
/// Safety factor of the step-size controller.
const SAFETY: f64 = 0.9;
/// Exponent of the controller: the estimate is of fourth order.
const EXPONENT: f64 = -0.2;

impl Integrator for Rkn64 {
    fn name(&self) -> &'static str {
        "rkn64"
    }

    fn integrate<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        avx2_or_baseline!(
            self.integrate_avx2(sys, p, obs),
            self.integrate_kernel(sys, p, obs),
        )
    }
}

/// Buffers of one integration (nothing is allocated per step).
struct Buffers {
    u: Vec<f64>,
    v: Vec<f64>,
    /// The stage's displacements.
    q: Vec<f64>,
    /// `f` at the step's start, the four stages and the step's end.
    f: [Vec<f64>; 6],
    /// `H` at the step's start, the four stages and the step's end.
    h: [Vec<f64>; 6],
    /// Damping accelerations `d/dt H` at the step's start.
    d: Vec<f64>,
    u_new: Vec<f64>,
    v_new: Vec<f64>,
    d_new: Vec<f64>,
    /// `u_new` minus the dense output's polynomial at the step's end (module docs).
    end_gap: Vec<f64>,
    out_u: Vec<f64>,
    out_v: Vec<f64>,
}

impl Rkn64 {
    /// [`Rkn64::integrate_kernel`] compiled for AVX2 (see [`Integrator::integrate`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn integrate_avx2<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        self.integrate_kernel(sys, p, obs)
    }

    /// The integration (module docs).
    #[inline(always)]
    fn integrate_kernel<S: MechanicalSystem, O: Observer>(
        &self,
        sys: &S,
        p: &Problem,
        obs: &mut O,
    ) -> Result<IntegratorStats, IntegrateError> {
        let n = sys.dof();
        p.check(n)?;
        Problem::refuse_internal(sys, self.name())?;
        let needs_dissipation = obs.needs_dissipation();
        // The Simpson midpoint writes velocities into the output buffer: with it, the
        // samples' velocities are computed too, so that none is a stale value.
        let needs_velocities = obs.needs_velocities() || needs_dissipation;
        if !sys.has_momentum_form() {
            return Err(IntegrateError::InvalidRequest(
                "rkn64 integrates a momentum form (every velocity-dependent force the time \
                 derivative of a function of the displacements: Tsuji's or Kuwabara-Kono's \
                 law, unclipped); this system has none, use dop853"
                    .into(),
            ));
        }
        let s = &self.settings;
        s.validate()
            .map_err(|(k, v, r)| IntegrateError::InvalidRequest(format!("{k} = {v}: {r}")))?;
        let scales = sys.scales();
        let (atol_u, atol_v) = (s.atol * scales.length, s.atol * scales.velocity);
        let rtol = s.rtol;
        let mut stats = IntegratorStats::default();
        let n_samples = p.n_samples();
        let zeros = vec![0.0; n];
        let six = || std::array::from_fn(|_| zeros.clone());
        let mut b = Buffers {
            u: p.u0.to_vec(),
            v: p.v0.to_vec(),
            q: p.u0.to_vec(),
            f: six(),
            h: six(),
            d: zeros.clone(),
            u_new: p.u0.to_vec(),
            v_new: p.v0.to_vec(),
            d_new: zeros.clone(),
            end_gap: zeros.clone(),
            out_u: p.u0.to_vec(),
            // Never read by an observer that needs no velocities: NaN, not stale values.
            out_v: if needs_velocities {
                p.v0.to_vec()
            } else {
                vec![f64::NAN; n]
            },
        };
        let mut m = sys.active_dof(&b.u, &b.v, 1);
        stats.samples = 1;
        if let ControlFlow::Break(()) = obs.sample_active(0.0, &b.u, &b.v, 0.0, m) {
            stats.stopped_early = true;
            return Ok(stats);
        }
        let mut next_sample = 1usize;
        if next_sample >= n_samples {
            return Ok(stats);
        }
        let super::rk::StepBounds {
            first: mut h,
            max: max_step,
            min: h_min,
        } = s.step_bounds(scales.time, p.t_end);
        let mut t = 0.0;
        let mut dissipated = 0.0;
        {
            let [f0, ..] = &mut b.f;
            let [h0, ..] = &mut b.h;
            sys.momentum_parts(&b.u, f0, h0, m);
        }
        let mut p0 = sys.damping_accelerations(&b.u, &b.v, &mut b.d, m);
        stats.rhs_evaluations += 1;
        let mut just_rejected = false;
        while t < p.t_end {
            if stats.steps + stats.rejected_steps >= s.max_steps {
                return Err(IntegrateError::TooManySteps {
                    max_steps: s.max_steps,
                    time: t,
                });
            }
            // Beads entering the window are at rest and feel no force: f, H, d and a are
            // zero there already.
            m = sys.active_dof(&b.u, &b.v, m);
            let last = t + h >= p.t_end * (1.0 - 1e-14);
            if last {
                h = p.t_end - t;
            }
            let err = attempt(sys, &mut b, m, h, (atol_u, atol_v), rtol);
            stats.rhs_evaluations += 5;
            if !err.is_finite() {
                stats.rejected_steps += 1;
                h *= 0.1;
                just_rejected = true;
                if h < h_min {
                    return Err(IntegrateError::NonFinite { time: t });
                }
                continue;
            }
            if err > 1.0 {
                stats.rejected_steps += 1;
                h *= (SAFETY * err.powf(EXPONENT)).clamp(MIN_SHRINK, 1.0);
                just_rejected = true;
                if h < h_min {
                    return Err(IntegrateError::StepSizeTooSmall { time: t, step: h });
                }
                continue;
            }
            // Accepted: the damping at the end (the next step's D0) and, for Simpson's
            // rule on the dissipated power, at the middle (from the interpolant).
            let p_end = sys.damping_accelerations(&b.u_new, &b.v_new, &mut b.d_new, m);
            end_gap(&mut b, m, h);
            let d_new = if needs_dissipation {
                dense(&mut b, m, h, 0.5, true);
                // The middle's damping accelerations are not needed: q is free scratch.
                let p_mid = sys.damping_accelerations(&b.out_u, &b.out_v, &mut b.q, m);
                stats.rhs_evaluations += 1;
                let d_new = dissipated + h / 6.0 * (p0 + 4.0 * p_mid + p_end);
                if !(p_mid.is_finite() && d_new.is_finite()) {
                    return Err(IntegrateError::NonFinite { time: t + h });
                }
                d_new
            } else {
                f64::NAN
            };
            if !p_end.is_finite() {
                return Err(IntegrateError::NonFinite { time: t + h });
            }
            let t_new = if last { p.t_end } else { t + h };
            stats.steps += 1;
            while next_sample < n_samples {
                let ts = p.sample_time(next_sample).min(p.t_end);
                if ts > t_new * (1.0 + 1e-14) {
                    break;
                }
                let theta = ((ts - t) / h).clamp(0.0, 1.0);
                dense(&mut b, m, h, theta, needs_velocities);
                let d_out = hermite_cubic(dissipated, d_new, p0, p_end, h, theta);
                stats.samples += 1;
                next_sample += 1;
                if let ControlFlow::Break(()) = obs.sample_active(ts, &b.out_u, &b.out_v, d_out, m)
                {
                    stats.stopped_early = true;
                    return Ok(stats);
                }
            }
            std::mem::swap(&mut b.u, &mut b.u_new);
            std::mem::swap(&mut b.v, &mut b.v_new);
            std::mem::swap(&mut b.d, &mut b.d_new);
            b.f.swap(0, 5);
            b.h.swap(0, 5);
            p0 = p_end;
            dissipated = d_new;
            t = t_new;
            let mut factor = if err == 0.0 {
                MAX_GROWTH
            } else {
                (SAFETY * err.powf(EXPONENT)).clamp(MIN_SHRINK, MAX_GROWTH)
            };
            if just_rejected {
                factor = factor.min(1.0);
            }
            just_rejected = false;
            h = (h * factor).min(max_step);
        }
        Ok(stats)
    }
}

/// `(sum_p coef[p] theta^p)` by Horner's rule.
#[inline(always)]
fn poly(coef: &[f64; 8], theta: f64) -> f64 {
    coef.iter().rev().fold(0.0, |x, &c| x * theta + c)
}

/// The dense output's weights at `theta` (module docs, "Dense output"): per stage
/// `h^2 beta_j` and `h beta'_j` on `F_j`, `h gamma_j` and `gamma'_j` on `H_j`, and the
/// `D0` pair `h^2 gamma_0`, `h gamma'_0`.
struct DenseWeights {
    f_u: [f64; 6],
    f_v: [f64; 6],
    h_u: [f64; 6],
    h_v: [f64; 6],
    d_u: f64,
    d_v: f64,
}

#[inline(always)]
fn dense_weights(h: f64, theta: f64) -> DenseWeights {
    let hh = h * h;
    DenseWeights {
        f_u: std::array::from_fn(|j| hh * poly(&BETA[j], theta)),
        f_v: std::array::from_fn(|j| h * poly(&BETA_PRIME[j], theta)),
        h_u: std::array::from_fn(|j| h * poly(&GAMMA[1 + j], theta)),
        h_v: std::array::from_fn(|j| poly(&GAMMA_PRIME[1 + j], theta)),
        d_u: hh * poly(&GAMMA[0], theta),
        d_v: h * poly(&GAMMA_PRIME[0], theta),
    }
}

/// The dense output's polynomial at `s = theta h` with the weights `w` of that `theta`,
/// over the window `m`: `u(t + s)` into `out_u` and, if given, `v(t + s)` into `out_v`,
/// before the end correction. The stage vectors are sliced to the window first, so the
/// loops run without bounds checks.
#[inline(always)]
fn dense_poly(
    b: &Buffers,
    w: &DenseWeights,
    m: usize,
    s: f64,
    out_u: &mut [f64],
    out_v: Option<&mut [f64]>,
) {
    let (u0, v0, d) = (&b.u[..m], &b.v[..m], &b.d[..m]);
    let f: [&[f64]; 6] = std::array::from_fn(|j| &b.f[j][..m]);
    let hs: [&[f64]; 6] = std::array::from_fn(|j| &b.h[j][..m]);
    let out_u = &mut out_u[..m];
    for k in 0..m {
        let base = v0[k] - hs[0][k];
        let mut u = u0[k] + s * base + w.d_u * d[k];
        for j in 0..6 {
            u += w.f_u[j] * f[j][k] + w.h_u[j] * hs[j][k];
        }
        out_u[k] = u;
    }
    if let Some(out_v) = out_v {
        let out_v = &mut out_v[..m];
        for k in 0..m {
            let mut v = v0[k] - hs[0][k] + w.d_v * d[k];
            for j in 0..6 {
                v += w.f_v[j] * f[j][k] + w.h_v[j] * hs[j][k];
            }
            out_v[k] = v;
        }
    }
}

/// `end_gap = u_new - u_dense(1)` (module docs, "Dense output").
#[inline(always)]
fn end_gap(b: &mut Buffers, m: usize, h: f64) {
    let w = dense_weights(h, 1.0);
    let mut gap = std::mem::take(&mut b.end_gap);
    dense_poly(b, &w, m, h, &mut gap, None);
    for (g, un) in gap[..m].iter_mut().zip(&b.u_new[..m]) {
        *g = un - *g;
    }
    b.end_gap = gap;
}

/// The step's dense output at `theta` into `out_u` and, with `velocities`, `out_v`
/// (module docs): the polynomial of the stages plus `theta^7` times the end gap, and its
/// derivative.
#[inline(always)]
fn dense(b: &mut Buffers, m: usize, h: f64, theta: f64, velocities: bool) {
    let w = dense_weights(h, theta);
    let t6 = theta.powi(6);
    let (gu, gv) = (t6 * theta, 7.0 * t6 / h);
    let (mut ou, mut ov) = (std::mem::take(&mut b.out_u), std::mem::take(&mut b.out_v));
    dense_poly(
        b,
        &w,
        m,
        theta * h,
        &mut ou,
        velocities.then_some(&mut ov[..]),
    );
    let gap = &b.end_gap[..m];
    for (o, g) in ou[..m].iter_mut().zip(gap) {
        *o += gu * g;
    }
    if velocities {
        for (o, g) in ov[..m].iter_mut().zip(gap) {
            *o += gv * g;
        }
    }
    b.out_u = ou;
    b.out_v = ov;
}

/// `out = u + s (v - H0) + h^2 w_d d + sum_j<I (fa_j F_j + wh_j H_j)` on the window, in
/// one pass (the j-sum unrolled for the stage's `I` earlier stages): a stage's or the
/// new step's displacements (module docs).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn combine<const I: usize>(
    out: &mut [f64],
    b_u: &[f64],
    b_v: &[f64],
    b_d: &[f64],
    f: &[Vec<f64>; 6],
    hs: &[Vec<f64>; 6],
    s: f64,
    wd: f64,
    fa: [f64; I],
    wh: [f64; I],
) {
    let m = out.len();
    let (u, v, d, h0) = (&b_u[..m], &b_v[..m], &b_d[..m], &hs[0][..m]);
    let fj: [&[f64]; I] = std::array::from_fn(|j| &f[j][..m]);
    let hj: [&[f64]; I] = std::array::from_fn(|j| &hs[j][..m]);
    for k in 0..m {
        let mut x = u[k] + s * (v[k] - h0[k]) + wd * d[k];
        for j in 0..I {
            x += fa[j] * fj[j][k] + wh[j] * hj[j][k];
        }
        out[k] = x;
    }
}

/// Stage `I` (1..4): its displacements into `q`, then `f` and `H` there.
#[inline(always)]
fn stage<S: MechanicalSystem, const I: usize>(sys: &S, b: &mut Buffers, m: usize, h: f64) {
    let hh = h * h;
    let fa: [f64; I] = std::array::from_fn(|j| hh * A[I][j]);
    let wh: [f64; I] = std::array::from_fn(|j| h * W[I][1 + j]);
    combine::<I>(
        &mut b.q[..m],
        &b.u,
        &b.v,
        &b.d,
        &b.f,
        &b.h,
        C[I] * h,
        hh * W[I][0],
        fa,
        wh,
    );
    let (fi, hi) = (&mut b.f[I], &mut b.h[I]);
    sys.momentum_parts(&b.q, fi, hi, m);
}

/// One trial step of length `h` from `(u, v)` with `f[0], h[0], d` over the window `m`:
/// fills `f[1..6], h[1..6], u_new, v_new` and returns the scaled max-norm error (NaN for
/// a non-finite trial state).
#[inline(always)]
fn attempt<S: MechanicalSystem>(
    sys: &S,
    b: &mut Buffers,
    m: usize,
    h: f64,
    atol: (f64, f64),
    rtol: f64,
) -> f64 {
    let hh = h * h;
    stage::<S, 1>(sys, b, m, h);
    stage::<S, 2>(sys, b, m, h);
    stage::<S, 3>(sys, b, m, h);
    stage::<S, 4>(sys, b, m, h);
    {
        let fa: [f64; 5] = std::array::from_fn(|j| hh * B[j]);
        let wh: [f64; 5] = std::array::from_fn(|j| h * W[5][1 + j]);
        combine::<5>(
            &mut b.u_new[..m],
            &b.u,
            &b.v,
            &b.d,
            &b.f,
            &b.h,
            h,
            hh * W[5][0],
            fa,
            wh,
        );
        let (f5, h5) = (&mut b.f[5], &mut b.h[5]);
        sys.momentum_parts(&b.u_new, f5, h5, m);
    }
    let (atol_u, atol_v) = atol;
    let mut worst = 0.0f64;
    let mut finite = true;
    let (u, v, un) = (&b.u[..m], &b.v[..m], &b.u_new[..m]);
    let vn = &mut b.v_new[..m];
    let (h0, h5) = (&b.h[0][..m], &b.h[5][..m]);
    let f = |j: usize| &b.f[j][..m];
    let (f0, f1, f2, f3, f4, f5) = (f(0), f(1), f(2), f(3), f(4), f(5));
    let bp: [f64; 6] = std::array::from_fn(|j| h * BP[j]);
    let bt: [f64; 5] = std::array::from_fn(|j| hh * BT[j]);
    let bpt: [f64; 6] = std::array::from_fn(|j| h * BPT[j]);
    let we: [f64; 6] = std::array::from_fn(|j| if j == 0 { hh * WE[0] } else { h * WE[j] });
    let hs = |j: usize| &b.h[j][..m];
    let (h1, h2, h3, h4, d) = (hs(1), hs(2), hs(3), hs(4), &b.d[..m]);
    for k in 0..m {
        vn[k] = v[k]
            + (h5[k] - h0[k])
            + (bp[0] * f0[k] + bp[2] * f2[k] + bp[3] * f3[k] + bp[4] * f4[k] + bp[5] * f5[k]);
        let eu = bt[0] * f0[k] + bt[1] * f1[k] + bt[2] * f2[k] + bt[3] * f3[k] + bt[4] * f4[k];
        let eh = we[0] * d[k]
            + we[1] * h0[k]
            + we[2] * h1[k]
            + we[3] * h2[k]
            + we[4] * h3[k]
            + we[5] * h4[k];
        let eu = eu.abs().max(eh.abs());
        let ev = bpt[0] * f0[k] + bpt[2] * f2[k] + bpt[3] * f3[k] + bpt[4] * f4[k] + bpt[5] * f5[k];
        let wu = atol_u + rtol * u[k].abs().max(un[k].abs());
        let wv = atol_v + rtol * v[k].abs().max(vn[k].abs());
        let (ru, rv) = (eu.abs() / wu, ev.abs() / wv);
        finite &= ru.is_finite() & rv.is_finite();
        worst = worst.max(ru).max(rv);
    }
    if finite {
        worst
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Nyström order conditions of a 6th-order pair for `u'' = f(u)` that involve the
    /// nodes alone (Hairer, Nørsett & Wanner, *Solving ODEs I*, II.14: `sum BP c^k =
    /// 1/(k+1)`, `sum B c^k = 1/((k+1)(k+2))`, row sums `sum_j A_ij = c_i^2 / 2`), the
    /// FSAL row, the error weights' consistency, and the quadrature weights' exactness.
    #[test]
    fn coefficients_satisfy_their_conditions() {
        for k in 0..6 {
            let s: f64 = (0..6).map(|j| BP[j] * C[j].powi(k)).sum();
            assert!((s - 1.0 / (k as f64 + 1.0)).abs() < 1e-14, "BP c^{k}: {s}");
        }
        for k in 0..5 {
            let s: f64 = (0..5).map(|j| B[j] * C[j].powi(k)).sum();
            let want = 1.0 / ((k as f64 + 1.0) * (k as f64 + 2.0));
            assert!((s - want).abs() < 1e-14, "B c^{k}: {s}");
        }
        for i in 1..5 {
            let s: f64 = A[i].iter().sum();
            assert!((s - 0.5 * C[i] * C[i]).abs() < 1e-14, "row {i}");
        }
        // The error estimates vanish on a constant force (both solutions exact there).
        assert!(BT.iter().sum::<f64>().abs() < 1e-14);
        assert!(BPT.iter().sum::<f64>().abs() < 1e-14);
        // W_i: exact for p(x) = x^e, e = 0..=degree, from p'(0) and p at c_0..c_{i-1}.
        for i in 1..6 {
            let (nodes, upto) = if i < 5 { (i, C[i]) } else { (5, 1.0) };
            for e in 0..=nodes {
                let deriv0 = if e == 1 { 1.0 } else { 0.0 };
                let q: f64 = W[i][0] * deriv0
                    + (0..nodes)
                        .map(|j| W[i][1 + j] * C[j].powi(e as i32))
                        .sum::<f64>();
                let exact = upto.powi(e as i32 + 1) / (e as f64 + 1.0);
                assert!((q - exact).abs() < 1e-13, "W_{i}, x^{e}: {q} vs {exact}");
            }
        }
    }
}
