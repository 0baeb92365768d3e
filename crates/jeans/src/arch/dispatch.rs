//! The run-time dispatch macro.

/// Defines the function `$name`, whose body is compiled twice: for the baseline, and with
/// the AVX-512 feature set of [`super::Isa::Avx512`] enabled (where the compiler vectorises
/// its maps 8 wide); the second runs where the condition holds (by default
/// [`super::avx512`]; an explicit `where cond` must imply it). In the body the constant
/// named after `|...|` is `true` in the AVX-512 build only, for the paths that differ (it
/// picks intrinsic kernels, or code built for AVX-512 alone). Generic parameters go in
/// brackets, each with one bound: `fn f[K: Kernel](x: &[f64]) -> f64 => |WIDE| { .. }`.
///
/// The two builds perform the same IEEE operations in the same order (Rust never contracts
/// `a * b + c` into an FMA), so they give the same bits unless the body says otherwise.
macro_rules! dispatch {
    (@cond) => { $crate::arch::avx512() };
    (@cond $cond:expr) => { $cond };
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident $([$($g:ident: $bound:path),* $(,)?])?
            ($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
        $(where $cond:expr)? => |$wide:ident| $body:block
    ) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name $(<$($g: $bound),*>)? ($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma,popcnt")]
            #[allow(clippy::too_many_arguments)]
            fn wide $(<$($g: $bound),*>)? ($($arg: $ty),*) $(-> $ret)? {
                #[allow(dead_code)]
                const $wide: bool = true;
                $body
            }
            #[cfg(target_arch = "x86_64")]
            if $crate::arch::dispatch!(@cond $($cond)?) {
                // SAFETY: the condition holds only where `isa()` found every feature of
                // `wide` on this CPU.
                #[allow(unsafe_code, clippy::let_unit_value)]
                let out = unsafe { wide $(::<$($g),*>)? ($($arg),*) };
                return out;
            }
            #[allow(dead_code)]
            const $wide: bool = false;
            $body
        }
    };
}
pub(crate) use dispatch;
