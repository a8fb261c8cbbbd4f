//! Run-time dispatch of element-wise loops to the widest vector unit: [`vectorised!`](crate::vectorised).

/// Calls a function compiled for the widest vector unit this CPU has (AVX-512, else AVX2, else
/// the build's baseline), found at run time: element-wise loops then run 16 lanes at a time
/// instead of the baseline's 4. The function must be `#[inline(always)]` so that its body is
/// compiled inside each variant. The arithmetic is the same in every variant (no contraction into
/// FMA), so the results are too.
#[macro_export]
macro_rules! vectorised {
    // A function generic over its vector width: `f::<WIDE, MEDIUM>(..)` runs `f::<WIDE>` on
    // AVX-512 and `f::<MEDIUM>` on AVX2 and the baseline.
    ($f:ident::<$wide:ident, $medium:ident>($($arg:expr),* $(,)?)) => {
        $crate::vectorised!(@on $f::<$wide>($($arg),*), $f::<$medium>($($arg),*))
    };
    ($f:ident($($arg:expr),* $(,)?)) => {
        $crate::vectorised!(@on $f($($arg),*), $f($($arg),*))
    };
    // `$wide` compiled for AVX-512, `$medium` for AVX2 and for the baseline.
    (@on $wide:expr, $medium:expr) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f")]
            unsafe fn wide(f: impl FnOnce()) {
                f()
            }
            #[target_feature(enable = "avx2")]
            unsafe fn medium(f: impl FnOnce()) {
                f()
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked just above).
                unsafe { wide(#[inline(always)] || $wide) }
            } else if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                unsafe { medium(#[inline(always)] || $medium) }
            } else {
                $medium
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            $medium
        }
    }};
}
