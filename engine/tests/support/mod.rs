//! Helpers shared by the engine's integration tests.

/// Whether a GPU (or wgpu's CPU fallback) adapter exists for the GPU part of `test`. Without one the
/// part is skipped with a printed reason, unless `MARUS_REQUIRE_GPU` is set (CI), where a missing
/// adapter must fail instead of passing silently.
pub fn gpu_available(test: &str) -> bool {
    let ok = marus_engine::gpu::GpuKernels::new().is_ok();
    if !ok {
        assert!(
            std::env::var_os("MARUS_REQUIRE_GPU").is_none(),
            "{test}: MARUS_REQUIRE_GPU is set but no wgpu adapter exists"
        );
        println!("{test}: GPU part skipped: no wgpu adapter on this machine");
    }
    ok
}
