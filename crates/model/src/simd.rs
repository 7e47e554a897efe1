//! The one run-time dispatch to AVX2 builds of the hot kernels (the chain's forces and
//! the integrators' stage loops).

/// Evaluates `$avx2`, a call of a `#[target_feature(enable = "avx2")]` build of a kernel,
/// and returns it from the enclosing function on x86-64 CPUs that have AVX2 (detected at
/// run time, once per process by the standard library); elsewhere evaluates to
/// `$baseline`, the same kernel as compiled. The AVX2 builds use 4-lane vectors without
/// FMA, so every value is the same IEEE sum and product as in the baseline (SSE2) build:
/// results do not depend on the CPU.
macro_rules! avx2_or_baseline {
    ($avx2:expr, $baseline:expr $(,)?) => {{
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the only precondition of a `#[target_feature(enable = "avx2")]`
            // function is that the CPU supports AVX2, checked on the line above.
            #[allow(unused_unsafe)]
            return unsafe { $avx2 };
        }
        $baseline
    }};
}
