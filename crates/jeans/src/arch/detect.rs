//! Instruction-set detection, once per process.

use std::sync::atomic::{AtomicU8, Ordering};

/// The instruction sets the vector kernels are built for.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Isa {
    /// AVX-512 F, VL and DQ with AVX2, FMA and POPCNT: the feature set every AVX-512 path
    /// is compiled for (every AVX-512 CPU since Skylake-SP has all of them).
    Avx512,
    /// AVX2 and FMA (the FMM's four-lane leaf-pair kernel).
    Avx2,
    Portable,
}

/// The best instruction set this CPU has, detected once. The environment variable
/// `JEANS_ISA=portable|avx2|avx512` caps it (to compare the paths in one build).
#[inline]
pub(crate) fn isa() -> Isa {
    // A plain load on the hot paths (the vector kernels check it per call); threads that
    // race to detect store the same value.
    match ISA.load(Ordering::Relaxed) {
        AVX512 => Isa::Avx512,
        AVX2 => Isa::Avx2,
        PORTABLE => Isa::Portable,
        _ => detect(),
    }
}

static ISA: AtomicU8 = AtomicU8::new(UNKNOWN);
const AVX512: u8 = 0;
const AVX2: u8 = 1;
const PORTABLE: u8 = 2;
const UNKNOWN: u8 = 3;

#[cold]
#[inline(never)]
fn detect() -> Isa {
    let isa = best_isa();
    let code = match isa {
        Isa::Avx512 => AVX512,
        Isa::Avx2 => AVX2,
        Isa::Portable => PORTABLE,
    };
    ISA.store(code, Ordering::Relaxed);
    isa
}

fn best_isa() -> Isa {
    let cap = std::env::var("JEANS_ISA").unwrap_or_default();
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        if (cap.is_empty() || cap == "avx512")
            && avx2
            && is_x86_feature_detected!("popcnt")
            && is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512vl")
            && is_x86_feature_detected!("avx512dq")
        {
            return Isa::Avx512;
        }
        if cap != "portable" && avx2 {
            return Isa::Avx2;
        }
    }
    let _ = cap;
    Isa::Portable
}

#[cfg(test)]
thread_local! {
    /// Set by the tests to run this thread's [`avx512`] paths portably.
    static FORCE_PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Puts this thread's [`avx512`] paths on the portable code (`true`) or back.
#[cfg(test)]
pub(crate) fn set_portable(on: bool) {
    FORCE_PORTABLE.with(|p| p.set(on));
}

/// Whether the AVX-512 paths of [`super::dispatch!`] run: `isa() == Isa::Avx512`, unless
/// a test put this thread on the portable path ([`set_portable`]).
#[inline]
pub(crate) fn avx512() -> bool {
    #[cfg(test)]
    if FORCE_PORTABLE.with(|p| p.get()) {
        return false;
    }
    isa() == Isa::Avx512
}

/// Proof that the AVX-512 paths may run: made only where [`avx512`] holds, so that a
/// loop can check once and hand the proof to the loads it makes (`load_records`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Avx512(());

impl Avx512 {
    #[inline]
    pub(crate) fn get() -> Option<Avx512> {
        avx512().then_some(Avx512(()))
    }
}

/// Every instruction set this CPU can run, for tests that compare the paths.
#[cfg(test)]
pub(crate) fn available_isas() -> Vec<Isa> {
    let mut isas = vec![Isa::Portable];
    if isa() != Isa::Portable {
        isas.push(Isa::Avx2);
    }
    if isa() == Isa::Avx512 {
        isas.push(Isa::Avx512);
    }
    isas
}
