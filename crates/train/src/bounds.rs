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
//! refused; the machine's memory is Linux's `MemAvailable` (`/proc/meminfo`), and elsewhere only
//! the hard cap [`HARD_CAP_BYTES`] applies.

use crate::error::{ModelError, Result};

/// The most bytes any one configuration may ask for, whatever the machine says: 1 TiB. Beyond it
/// a size is a typo, not a model, on every machine this project targets.
pub const HARD_CAP_BYTES: u64 = 1 << 40;

/// Bytes of memory this machine has available now: `MemAvailable` of `/proc/meminfo` on Linux,
/// `None` elsewhere or when it cannot be read.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_mem_available(&text)
}

/// `MemAvailable` of a `/proc/meminfo` text, in bytes.
fn parse_mem_available(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line
        .trim_start_matches("MemAvailable:")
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
            "the {} ({a} bytes) this machine has available",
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
