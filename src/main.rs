//! The `rrv` command: parses arguments, runs one command, prints an error
//! chain once and exits 0 on success, 2 on bad input or usage, 1 on other
//! failures, 130 / 143 when SIGINT / SIGTERM stops it (the unfinished
//! temporaries removed first). Everything it does is in [`cli`];
//! algorithms live in the library.

mod cli;

fn main() {
    keep_freed_memory_for_reuse();
    rrv::gpu::rasterize_software_passes_inline();
    rrv::gpu::quiet_headless_device_selection();
    std::process::exit(cli::run());
}

/// Asks glibc's allocator to keep freed memory for reuse instead of handing
/// it back to the kernel at once. Mesa's software rasterizer allocates and
/// frees its vertex and bin buffers for every draw and submission; with
/// glibc's defaults the freed top of the heap is trimmed each time and
/// faulted in again, zeroed (half a million page faults, a second of
/// kernel time, on room3 at divide 1). Blocks of 512 KiB and more still
/// come from mmap and go back when freed; up to 32 MiB of free heap is
/// kept. Measured in docs/performance.md.
fn keep_freed_memory_for_reuse() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before
    // any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 512 << 10);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 32 << 20);
    }
}
