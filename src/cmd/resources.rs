//! Resources of this process: the CPU time and peak memory that the JSON summaries and the
//! benchmarks report, and how a render asks glibc to share its memory between threads.

/// User plus system CPU seconds of the whole process (every thread).
pub fn cpu_seconds() -> f64 {
    let u = rusage();
    let t = |tv: libc::timeval| tv.tv_sec as f64 + tv.tv_usec as f64 * 1e-6;
    u.map_or(0.0, |u| t(u.ru_utime) + t(u.ru_stime))
}

/// Peak resident set size in bytes: Linux's VmHWM, this program's own high-water mark.
/// getrusage's ru_maxrss is the fallback: on Linux it also counts the pages of the process
/// that forked this one as they were before exec, so a render started by a large parent
/// (a test harness) reported the parent's size.
pub fn peak_rss_bytes() -> u64 {
    vm_hwm().unwrap_or_else(|| rusage().map_or(0, |u| u.ru_maxrss as u64 * 1024))
}

/// "VmHWM:   12345 kB" of /proc/self/status, in bytes.
fn vm_hwm() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line["VmHWM:".len()..]
        .trim()
        .strip_suffix("kB")?
        .trim()
        .parse()
        .ok()?;
    Some(kb * 1024)
}

fn rusage() -> Option<libc::rusage> {
    // SAFETY: getrusage only writes the struct it is given, which is plain data.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    (unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } == 0).then_some(u)
}

/// Lets every thread of this process allocate from one malloc arena (glibc's `M_ARENA_MAX`),
/// unless the user's environment sets `MALLOC_ARENA_MAX`. For rendering in this process
/// (`render`, `animate` without a farm): once tracing starts its threads allocate little (a
/// band's buffers), and the arena glibc would give each thread only keeps what it freed
/// resident (spheres-dof's peak, one thread: 11.8-12.0 -> 11.2-11.3 MiB). Not for the farm's
/// services, whose async tasks allocate on every thread. Call it before any thread is
/// spawned.
pub fn share_one_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // SAFETY: mallopt sets an allocator parameter and touches no memory of ours; no
        // other thread exists yet to be allocating.
        unsafe {
            libc::mallopt(libc::M_ARENA_MAX, 1);
        }
    }
}
