//! The one run-time AVX2 dispatch of the hot loops.

/// Defines `fn $name`, which runs `$body` (an `#[inline(always)]` function with the same
/// parameters) in a copy compiled for AVX2 when the running CPU has it, else in the baseline
/// build. The bodies are plain safe loops without fused multiply-adds, so both copies do the
/// same operations in the same order and round identically; AVX2 only widens the vectors.
///
/// Generic parameters are written in brackets: declared after the name, passed after the body
/// (`fn f[const N: usize](x: &[f64]) => f_body[N];`).
macro_rules! avx2_dispatch {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident[$($gen:tt)*]($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
            => $body:ident[$($garg:tt)*];
    ) => {
        $(#[$attr])*
        $vis fn $name<$($gen)*>($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn with_avx2<$($gen)*>($($arg: $ty),*) $(-> $ret)? {
                    $body::<$($garg)*>($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the only precondition of calling a `#[target_feature(enable =
                    // "avx2")]` function is that the running CPU supports AVX2, which the line
                    // above just checked. Its body is safe code (slice indexing is
                    // bounds-checked).
                    return unsafe { with_avx2::<$($garg)*>($($arg),*) };
                }
            }
            $body::<$($garg)*>($($arg),*)
        }
    };
}
