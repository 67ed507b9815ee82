//! Sizes checked before they are allocated: what a configuration's buffers would
//! need, in bytes and with checked arithmetic, against what the machine has; and allocations of
//! the large buffers that fail with an error instead of aborting the process.
//!
//! Why: a size that passes "positive" can still multiply into a buffer no machine holds
//! (`latent = 100000` is 4·10¹⁰ values per transition matrix); Rust's `vec!` then aborts the
//! process, or the kernel kills it after it has eaten every page. Counting first turns that into
//! one line naming the key and the bytes.
//!
//! The counts are lower bounds (only what is surely allocated), so a run that fits is never
//! refused. The memory they are compared with ([`available_memory`]) is the least of what the
//! process may still take: Linux's `MemAvailable` (`/proc/meminfo`), the room left under its
//! cgroup's memory limit (v2 `memory.max`, or v1 `memory.limit_in_bytes`, of every ancestor) and
//! under its address-space limit (`RLIMIT_AS`, `ulimit -v`); elsewhere only the hard cap
//! [`HARD_CAP_BYTES`] applies.

use crate::error::{ModelError, Result};

/// The most bytes any one configuration may ask for, whatever the machine says: 1 TiB. Beyond it
/// a size is a typo, not a model, on every machine this project targets.
pub const HARD_CAP_BYTES: u64 = 1 << 40;

/// Bytes this process may still allocate now: the least of the machine's `MemAvailable`, the
/// room under its cgroup's memory limit and the room under its address-space limit
/// (`RLIMIT_AS`), each where it is set and readable (Linux); `None` when none is known.
///
/// Why all three: a job under a container's or a scheduler's limit (a cgroup) or under
/// `ulimit -v` is killed or refused at its limit, not at the machine's free memory, so a size
/// checked against `MemAvailable` alone would pass and then abort on its allocation.
pub fn available_memory() -> Option<u64> {
    let read = |p: &str| std::fs::read_to_string(p).ok();
    let meminfo = read("/proc/meminfo").and_then(|t| parse_mem_available(&t));
    let cgroup = read("/proc/self/cgroup").and_then(|t| cgroup_room(&t, |p| read(p)));
    let address_space = read("/proc/self/limits").and_then(|limits| {
        let used = read("/proc/self/status").and_then(|s| parse_vm_size(&s));
        address_space_room(&limits, used)
    });
    [meminfo, cgroup, address_space].into_iter().flatten().min()
}

/// The room left under the memory limits of the cgroups in `proc_self_cgroup` (the text of
/// `/proc/self/cgroup`), each file read by `read` from `/sys/fs/cgroup`: v2 (`0::/path`)
/// `memory.max − memory.current`, v1 (`N:memory:/path`, under `memory/`)
/// `memory.limit_in_bytes − memory.usage_in_bytes`, of the process's own cgroup and of every
/// ancestor (a parent's limit binds its children too), the least; `None` when no limit is set
/// (`max`, or v1's "unlimited" of nearly 2⁶³) or readable.
fn cgroup_room(proc_self_cgroup: &str, read: impl Fn(&str) -> Option<String>) -> Option<u64> {
    // v1 writes "no limit" as the largest page multiple below 2^63; nothing real is that large.
    const V1_UNLIMITED: u64 = 1 << 62;
    let mut room: Option<u64> = None;
    for line in proc_self_cgroup.lines() {
        let mut parts = line.splitn(3, ':');
        let (Some(_), Some(controllers), Some(path)) = (parts.next(), parts.next(), parts.next())
        else {
            continue;
        };
        let (dir, limit_file, usage_file) = if controllers.is_empty() {
            ("/sys/fs/cgroup", "memory.max", "memory.current")
        } else if controllers.split(',').any(|c| c == "memory") {
            (
                "/sys/fs/cgroup/memory",
                "memory.limit_in_bytes",
                "memory.usage_in_bytes",
            )
        } else {
            continue;
        };
        // The cgroup and its ancestors up to the root of the mount.
        let mut rel = path.trim_end_matches('/');
        loop {
            let base = format!("{dir}{rel}");
            let limit = read(&format!("{base}/{limit_file}"))
                .and_then(|t| t.trim().parse::<u64>().ok())
                .filter(|&l| l < V1_UNLIMITED);
            if let Some(limit) = limit {
                let used = read(&format!("{base}/{usage_file}"))
                    .and_then(|t| t.trim().parse::<u64>().ok())
                    .unwrap_or(0);
                let left = limit.saturating_sub(used);
                room = Some(room.map_or(left, |r| r.min(left)));
            }
            match rel.rfind('/') {
                Some(i) => rel = &rel[..i],
                None => break,
            }
        }
    }
    room
}

/// The room left under the soft address-space limit of `/proc/self/limits` ("Max address
/// space", bytes; "unlimited" is none) given `used` bytes of address space already mapped
/// (`VmSize`); `None` without a limit.
fn address_space_room(limits: &str, used: Option<u64>) -> Option<u64> {
    let line = limits
        .lines()
        .find(|l| l.starts_with("Max address space"))?;
    let soft = line
        .trim_start_matches("Max address space")
        .split_whitespace()
        .next()?;
    let limit: u64 = soft.parse().ok()?;
    Some(limit.saturating_sub(used.unwrap_or(0)))
}

/// `VmSize` of a `/proc/self/status` text (the address space mapped now), in bytes.
fn parse_vm_size(text: &str) -> Option<u64> {
    kib_field(text, "VmSize:")
}

/// `MemAvailable` of a `/proc/meminfo` text, in bytes.
fn parse_mem_available(text: &str) -> Option<u64> {
    kib_field(text, "MemAvailable:")
}

/// The value of the `key` line (`"MemAvailable:"`) of a `/proc` text in kB, in bytes.
fn kib_field(text: &str, key: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with(key))?;
    let kib: u64 = line
        .trim_start_matches(key)
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    kib.checked_mul(1024)
}

pub use crate::error::human_bytes;

/// A product of sizes with checked arithmetic: `None` when it does not fit a `u64`.
pub fn product(factors: &[usize]) -> Option<u64> {
    factors
        .iter()
        .try_fold(1u64, |acc, &f| acc.checked_mul(u64::try_from(f).ok()?))
}

/// A sum with checked arithmetic: `None` when a term or the sum is `None` or overflows.
pub fn sum(terms: &[Option<u64>]) -> Option<u64> {
    terms.iter().try_fold(0u64, |acc, t| acc.checked_add((*t)?))
}

/// Refuses `bytes` (`None`: more than a `u64` counts) for `what` when they exceed
/// [`HARD_CAP_BYTES`] or `available` (the machine's memory, when known), naming the key as the
/// user wrote it (`field = value`).
///
/// # Errors
/// [`ModelError::TooLarge`].
pub fn check_bytes(
    field: &'static str,
    value: impl std::fmt::Display,
    what: &str,
    bytes: Option<u64>,
    available: Option<u64>,
) -> Result<()> {
    let too_large = |limit: String| ModelError::TooLarge {
        field,
        value: value.to_string(),
        what: what.to_string(),
        bytes,
        limit,
    };
    let Some(b) = bytes else {
        return Err(too_large(format!(
            "the hard cap of 1 TiB ({HARD_CAP_BYTES} bytes)"
        )));
    };
    if b > HARD_CAP_BYTES {
        return Err(too_large(format!(
            "the hard cap of 1 TiB ({HARD_CAP_BYTES} bytes)"
        )));
    }
    if let Some(a) = available
        && b > a
    {
        return Err(too_large(format!(
            "the {} ({a} bytes) this process has available",
            human_bytes(a)
        )));
    }
    Ok(())
}

/// A zeroed buffer of `len` values, allocated fallibly: an allocation the system refuses (an
/// address-space limit, no memory) is [`ModelError::OutOfMemory`] naming `what`, not an abort.
///
/// # Errors
/// [`ModelError::OutOfMemory`].
pub fn try_zeroed<T: Copy + Default>(len: usize, what: &'static str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len)
        .map_err(|_| ModelError::OutOfMemory {
            what,
            bytes: product(&[len, std::mem::size_of::<T>()]),
        })?;
    v.resize(len, T::default());
    Ok(v)
}

/// Asks the allocator for `bytes` at once and gives them back, so that a model whose parameters
/// the system cannot hold fails with [`ModelError::OutOfMemory`] before its layers are built one
/// infallible allocation at a time. It proves nothing under overcommit (the pages are never
/// touched), but it catches what aborts: an address-space limit (`ulimit -v`) or a request
/// larger than the allocator can map.
///
/// # Errors
/// [`ModelError::OutOfMemory`].
pub fn probe_allocation(bytes: u64, what: &'static str) -> Result<()> {
    let oom = || ModelError::OutOfMemory {
        what,
        bytes: Some(bytes),
    };
    let len = usize::try_from(bytes).map_err(|_| oom())?;
    let mut v: Vec<u8> = Vec::new();
    v.try_reserve_exact(len).map_err(|_| oom())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn meminfo_is_read_in_bytes() {
        let text = "MemTotal:       131072000 kB\nMemFree:   1 kB\nMemAvailable:    2048 kB\n";
        assert_eq!(parse_mem_available(text), Some(2048 * 1024));
        assert_eq!(parse_mem_available("MemTotal: 5 kB\n"), None);
    }

    #[test]
    fn the_address_space_limit_leaves_the_limit_less_what_is_mapped() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units     \n\
                      Max stack size            8388608              unlimited            bytes     \n\
                      Max address space         2048000000           unlimited            bytes     \n";
        assert_eq!(
            address_space_room(limits, Some(48_000_000)),
            Some(2_000_000_000)
        );
        // More mapped than the limit (a limit set after the mappings): no room, not an overflow.
        assert_eq!(address_space_room(limits, Some(u64::MAX)), Some(0));
        let unlimited =
            "Max address space         unlimited            unlimited            bytes     \n";
        assert_eq!(address_space_room(unlimited, Some(1)), None);
        assert_eq!(
            address_space_room("Max open files 1024 1024 files\n", None),
            None
        );
        assert_eq!(
            parse_vm_size("Name:\tmts3\nVmPeak:\t  9 kB\nVmSize:\t  4 kB\n"),
            Some(4096)
        );
    }

    #[test]
    fn the_tightest_cgroup_limit_of_the_group_and_its_ancestors_counts() {
        let files = std::collections::HashMap::from([
            ("/sys/fs/cgroup/job/step/memory.max", "max\n"),
            ("/sys/fs/cgroup/job/step/memory.current", "100\n"),
            ("/sys/fs/cgroup/job/memory.max", "1000\n"),
            ("/sys/fs/cgroup/job/memory.current", "400\n"),
            ("/sys/fs/cgroup/memory.max", "max\n"),
        ]);
        let read = |p: &str| files.get(p).map(|s| s.to_string());
        // The step has no limit of its own; its parent's 1000 bytes, 400 used, bind it.
        assert_eq!(cgroup_room("0::/job/step\n", read), Some(600));
        assert_eq!(cgroup_room("0::/\n", read), None);
        // v1: the memory controller's line; "unlimited" is 2^63 less a page.
        let v1 = std::collections::HashMap::from([
            (
                "/sys/fs/cgroup/memory/a/memory.limit_in_bytes",
                "9223372036854771712\n",
            ),
            ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "5000\n"),
            ("/sys/fs/cgroup/memory/memory.usage_in_bytes", "6000\n"),
        ]);
        let read = |p: &str| v1.get(p).map(|s| s.to_string());
        assert_eq!(cgroup_room("9:pids:/a\n4:memory:/a\n", read), Some(0));
        assert_eq!(cgroup_room("4:cpu:/a\n", read), None);
    }

    #[test]
    fn products_and_sums_overflow_to_none() {
        assert_eq!(product(&[3, 4, 5]), Some(60));
        assert_eq!(product(&[usize::MAX, 2]), None);
        assert_eq!(sum(&[Some(1), Some(2)]), Some(3));
        assert_eq!(sum(&[Some(u64::MAX), Some(1)]), None);
        assert_eq!(sum(&[Some(1), None]), None);
    }

    #[test]
    fn bytes_over_the_machine_or_the_cap_are_refused_with_both_numbers() {
        assert!(check_bytes("latent", 30, "the model", Some(1000), Some(2000)).is_ok());
        let e = check_bytes("latent", 100000, "the model", Some(3000), Some(2000)).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("latent = 100000"), "{msg}");
        assert!(
            msg.contains("3000 bytes") && msg.contains("2000 bytes"),
            "{msg}"
        );
        let e = check_bytes("latent", 1, "x", Some(HARD_CAP_BYTES + 1), None).unwrap_err();
        assert!(e.to_string().contains("hard cap"), "{e}");
        let e = check_bytes("latent", u64::MAX, "x", None, None).unwrap_err();
        assert!(e.to_string().contains("more than 2^64"), "{e}");
    }

    #[test]
    fn a_refused_allocation_is_an_error_not_an_abort() {
        // Half the address space: no allocator grants it, and `vec!` would abort the process.
        let e = try_zeroed::<f32>(usize::MAX / 8, "prediction means").unwrap_err();
        assert!(matches!(e, ModelError::OutOfMemory { .. }), "{e}");
        assert!(e.to_string().contains("prediction means"), "{e}");
        assert!(probe_allocation(u64::MAX / 2, "parameters").is_err());
        assert_eq!(try_zeroed::<f32>(3, "x").unwrap(), vec![0.0; 3]);
    }
}
