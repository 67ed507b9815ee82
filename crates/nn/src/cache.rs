//! The CPU's data caches, as the operating system reports them: what the blocking of work
//! (micro-batches of rows, `mts3_ssm`'s training and prediction) is sized from, instead of a
//! constant tuned on one machine.
//!
//! On Linux the sizes come from `/sys/devices/system/cpu/cpu0/cache/index*/` (level, type,
//! size), read once per process. Elsewhere, or when they cannot be read, [`CacheSizes::detect`]
//! falls back to [`CacheSizes::FALLBACK`].

use std::sync::OnceLock;

/// Per-core data cache sizes in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CacheSizes {
    /// Level-1 data cache.
    pub l1d: usize,
    /// Level-2 cache (unified or data).
    pub l2: usize,
    /// Where the sizes come from: `"sysfs"` or `"fallback"`.
    pub source: &'static str,
}

impl CacheSizes {
    /// What [`detect`](Self::detect) returns when the system does not say: 32 KiB L1d and
    /// 1 MiB L2, between the 512 KiB and 2 MiB of the x86-64 server cores this project runs on.
    pub const FALLBACK: CacheSizes = CacheSizes {
        l1d: 32 << 10,
        l2: 1 << 20,
        source: "fallback",
    };

    /// The caches of the first CPU, read once and remembered.
    pub fn detect() -> CacheSizes {
        static DETECTED: OnceLock<CacheSizes> = OnceLock::new();
        *DETECTED.get_or_init(|| read_sysfs().unwrap_or(Self::FALLBACK))
    }
}

/// `"512K"`, `"2048K"`, `"1M"`, `"32768"` as bytes.
pub fn parse_cache_size(s: &str) -> Option<usize> {
    let s = s.trim();
    let (digits, unit) = match s.char_indices().find(|(_, c)| !c.is_ascii_digit()) {
        Some((i, _)) => s.split_at(i),
        None => (s, ""),
    };
    let n: usize = digits.parse().ok()?;
    let scale = match unit.trim() {
        "" => 1,
        "K" | "KB" | "KiB" => 1 << 10,
        "M" | "MB" | "MiB" => 1 << 20,
        _ => return None,
    };
    n.checked_mul(scale).filter(|&b| b > 0)
}

fn read_sysfs() -> Option<CacheSizes> {
    let base = std::path::Path::new("/sys/devices/system/cpu/cpu0/cache");
    let (mut l1d, mut l2) = (None, None);
    for entry in std::fs::read_dir(base).ok()?.flatten() {
        let dir = entry.path();
        let read = |name: &str| std::fs::read_to_string(dir.join(name)).ok();
        let (Some(level), Some(kind), Some(size)) = (read("level"), read("type"), read("size"))
        else {
            continue;
        };
        let Some(size) = parse_cache_size(&size) else {
            continue;
        };
        match (level.trim(), kind.trim()) {
            ("1", "Data" | "Unified") => l1d = Some(size),
            ("2", "Data" | "Unified") => l2 = Some(size),
            _ => {}
        }
    }
    Some(CacheSizes {
        l1d: l1d.unwrap_or(CacheSizes::FALLBACK.l1d),
        l2: l2?,
        source: "sysfs",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_as_sysfs_writes_them() {
        assert_eq!(parse_cache_size("512K\n"), Some(512 << 10));
        assert_eq!(parse_cache_size("2048K"), Some(2 << 20));
        assert_eq!(parse_cache_size("1M"), Some(1 << 20));
        assert_eq!(parse_cache_size("32768"), Some(32768));
        assert_eq!(parse_cache_size("0K"), None);
        assert_eq!(parse_cache_size("K"), None);
        assert_eq!(parse_cache_size("12X"), None);
    }

    #[test]
    fn detection_gives_plausible_sizes() {
        let c = CacheSizes::detect();
        assert!(c.l1d >= 4 << 10 && c.l2 >= 64 << 10, "{c:?}");
        assert!(c.l2 >= c.l1d, "{c:?}");
        assert_eq!(c, CacheSizes::detect());
    }
}
