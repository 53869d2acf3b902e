//! Run-time selected compilations of the CPU backend's hottest vectorised loops.
//!
//! The release build targets baseline x86-64 (SSE2), where a 32-bit vector multiply takes five
//! instructions and a vector holds 4 voxel indices or 8 stick steps. Each loop declared with
//! [`with_cpu_clones!`] is also compiled for AVX2 (twice the lanes, a one-instruction multiply), and
//! the `multiversion` crate picks that clone on a CPU that has AVX2, once, by CPUID. Both compile the
//! same integer arithmetic, so they give the same bytes; [`Build::Portable`] runs the baseline one, for
//! the tests that compare the two on a CPU with AVX2. The one `unsafe` step, calling a function compiled
//! for AVX2, is in `multiversion`'s generated dispatch, behind its CPUID check; this crate has none.

/// Which compilation of a loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Build {
    /// The clone for the best instruction set this CPU has (detected at run time).
    ForThisCpu,
    /// The baseline x86-64 compilation, which every CPU the binary runs on can execute.
    Portable,
}

/// `fn $name(build: Build, args) = $body(args)`: `$body` (an `#[inline(always)]` function) compiled
/// as [`Build`] says, the AVX2 clone where the CPU has it.
macro_rules! with_cpu_clones {
    ($(#[$doc:meta])* $vis:vis fn $name:ident = $body:ident($($arg:ident: $ty:ty),* $(,)?);) => {
        $(#[$doc])*
        $vis fn $name(build: $crate::cpu::clones::Build, $($arg: $ty),*) {
            #[multiversion::multiversion(targets("x86_64+avx2"))]
            fn for_this_cpu($($arg: $ty),*) {
                $body($($arg),*);
            }
            match build {
                $crate::cpu::clones::Build::ForThisCpu => for_this_cpu($($arg),*),
                $crate::cpu::clones::Build::Portable => $body($($arg),*),
            }
        }
    };
}
pub(crate) use with_cpu_clones;
