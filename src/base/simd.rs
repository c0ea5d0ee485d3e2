//! Runtime CPU dispatch. Wheels target baseline x86-64 (SSE2); the hot kernels are written as
//! plain, register-blocked Rust and compiled a second time with AVX2 and FMA enabled, chosen at
//! run time. Without explicit `mul_add` the compiler never fuses multiply-adds, and `mul_add`
//! is one correctly rounded fused multiply-add on every path (the FMA instruction there and on
//! aarch64, the C library's `fmaf` on an x86-64 CPU without FMA: slow, but the same bits), so
//! both builds give bit-identical results.

/// Defines `fn $name(args) -> ret` that calls `$imp(args)` compiled for AVX2 + FMA when the
/// running CPU has both, and the baseline build otherwise. `$imp` should be `#[inline(always)]`.
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) -> $ret:ty => $imp:ident) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments, clippy::unused_unit)]
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments, clippy::unused_unit)]
                unsafe fn avx2($($arg: $ty),*) -> $ret {
                    $imp($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the running CPU supports AVX2 and FMA (checked just above).
                    return unsafe { avx2($($arg),*) };
                }
            }
            $imp($($arg),*)
        }
    };
}

pub(crate) use avx2_dispatch;

/// The largest of `floor` and the values of `v` (no NaN expected), as eight independent lanes
/// so that the compiler vectorises it; max is exact, so the lane order does not matter.
#[inline(always)]
pub(crate) fn max_or(v: &[f32], floor: f32) -> f32 {
    let mut lanes = [floor; 8];
    let (chunks, rest) = v.as_chunks::<8>();
    for c in chunks {
        for l in 0..8 {
            lanes[l] = if c[l] > lanes[l] { c[l] } else { lanes[l] };
        }
    }
    lanes
        .iter()
        .chain(rest)
        .fold(floor, |m, &x| if x > m { x } else { m })
}
