//! Run-time CPU-feature dispatch for the lane-group kernels.
//!
//! The models are plain `f64`/[`crate::F64x8`] code; compiled inside a function with
//! AVX2 or AVX-512 enabled, LLVM vectorizes them for that width. A wheel built for the
//! baseline CPU thus still uses the widest vectors the running CPU has. No feature
//! changes the results: Rust never fuses a multiply and an add by itself, and every
//! operation used is correctly rounded, so every level gives the same bits.

/// A unit of work to compile once per instruction-set level.
///
/// Implementors must mark `run` `#[inline(always)]` (and everything it calls in the
/// hot loop), so that it is compiled into each dispatch target.
pub trait SimdKernel {
    /// What the work returns.
    type Output;
    /// Does the work.
    fn run(self) -> Self::Output;
}

/// Instruction-set levels a kernel can be dispatched to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    /// The build's baseline (SSE2 on x86-64), and every non-x86 target.
    Baseline,
    /// AVX2 (256-bit vectors).
    Avx2,
    /// AVX-512 F/DQ/VL (512-bit vectors).
    Avx512,
}

impl SimdLevel {
    /// The widest level this CPU supports.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl")
            {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Self::Avx2;
            }
        }
        Self::Baseline
    }

    /// The name used in benchmarks and logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Baseline => "baseline",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }

    /// Runs `kernel` compiled for this level (falls back to the baseline when the
    /// CPU lacks it, so a level can never be forced onto a CPU that would fault).
    #[inline(always)]
    pub fn run<K: SimdKernel>(self, kernel: K) -> K::Output {
        #[cfg(target_arch = "x86_64")]
        {
            let level = self.min(Self::detect());
            // SAFETY: `detect` confirmed the CPU has the features each target enables.
            match level {
                Self::Avx512 => return unsafe { run_avx512(kernel) },
                Self::Avx2 => return unsafe { run_avx2(kernel) },
                Self::Baseline => {}
            }
        }
        kernel.run()
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx")]
unsafe fn run_avx2<K: SimdKernel>(kernel: K) -> K::Output {
    kernel.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,avx")]
unsafe fn run_avx512<K: SimdKernel>(kernel: K) -> K::Output {
    kernel.run()
}
