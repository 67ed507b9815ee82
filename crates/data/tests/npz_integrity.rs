//! Integrity of `.npz` / `.npy` input: a member that fails its zip CRC-32 is refused naming the
//! file and the member, and the sizes a header claims are checked against the bytes that are
//! there before anything of that size is allocated.

use std::path::{Path, PathBuf};

use mts3_data::{DataError, read_mts3_npz, read_npy};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-npz-integrity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The zip CRC-32 (IEEE, reflected), to write archives whose members are wrong but intact.
fn crc32(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 == 1 {
                (c >> 1) ^ 0xedb8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// The stored (uncompressed) members of a zip archive: (name, offset of the data, length).
fn stored_members(zip: &[u8]) -> Vec<(String, usize, usize)> {
    let mut out = Vec::new();
    let mut at = 0;
    while zip[at..].starts_with(b"PK\x03\x04") {
        let u16_at = |o: usize| usize::from(u16::from_le_bytes([zip[at + o], zip[at + o + 1]]));
        let u32_at = |o: usize| u32::from_le_bytes(zip[at + o..at + o + 4].try_into().unwrap());
        assert_eq!(u16_at(8), 0, "the fixture's members are stored");
        let (mut size, name_len, extra_len) = (u32_at(18) as usize, u16_at(26), u16_at(28));
        let name = String::from_utf8(zip[at + 30..at + 30 + name_len].to_vec()).unwrap();
        let data = at + 30 + name_len + extra_len;
        if size == 0xffff_ffff {
            // numpy writes zip64 entries: the sizes are in the extra field of id 1.
            let extra = &zip[at + 30 + name_len..data];
            assert_eq!(&extra[..2], &[1, 0]);
            size = u64::from_le_bytes(extra[4..12].try_into().unwrap()) as usize;
        }
        out.push((name, data, size));
        at = data + size;
    }
    out
}

/// Sets the CRC-32 of member `name` in its local header and in the central directory to that
/// of its (changed) data.
fn reseal(zip: &mut [u8], name: &str) {
    let (_, data, size) = stored_members(zip)
        .into_iter()
        .find(|m| m.0 == name)
        .unwrap();
    let crc = crc32(&zip[data..data + size]).to_le_bytes();
    let local = data - 30 - name.len();
    let local = (0..=local)
        .rev()
        .find(|&i| zip[i..].starts_with(b"PK\x03\x04"))
        .unwrap();
    zip[local + 14..local + 18].copy_from_slice(&crc);
    let mut at = 0;
    while let Some(i) = zip[at..].windows(4).position(|w| w == b"PK\x01\x02") {
        let c = at + i;
        let name_len = usize::from(u16::from_le_bytes([zip[c + 28], zip[c + 29]]));
        if &zip[c + 46..c + 46 + name_len] == name.as_bytes() {
            zip[c + 16..c + 20].copy_from_slice(&crc);
        }
        at = c + 4;
    }
}

fn npy_reason<T>(r: Result<T, DataError>, file: &Path) -> (String, String) {
    match r {
        Err(DataError::Npy { path, key, reason }) => {
            assert_eq!(path, file);
            (key, reason)
        }
        Err(e) => panic!("expected DataError::Npy, got {e}"),
        Ok(_) => panic!("expected DataError::Npy, {} loaded", file.display()),
    }
}

#[test]
fn a_flipped_byte_inside_a_member_is_refused_naming_the_file_and_the_member() {
    let good = std::fs::read(fixture("mts3_small_stored.npz")).unwrap();
    let members = stored_members(&good);
    assert_eq!(members.len(), 6);
    // Any byte of any member's values, one at a time (a value changed, the archive still a
    // valid zip): each is refused, naming the member, as Python's zipfile does.
    for (name, data, size) in &members {
        for at in (data + 128..data + size).step_by(7) {
            let mut bad = good.clone();
            bad[at] ^= 0x04;
            let p = tmp("flipped.npz");
            std::fs::write(&p, &bad).unwrap();
            let (key, reason) = npy_reason(read_mts3_npz(&p, 50.0), &p);
            assert_eq!(format!("{key}.npy"), *name);
            assert!(
                reason.contains(&format!("member `{name}`")) && reason.contains("CRC-32"),
                "{reason}"
            );
            let msg = read_mts3_npz(&p, 50.0).unwrap_err().to_string();
            assert!(msg.contains("flipped.npz") && msg.contains(name), "{msg}");
        }
    }
    // The same flip in a compressed archive is refused too (by the inflater or the CRC-32).
    // (Its first member, `train_obs.npy`, deflated: 144 bytes from byte 63, after a 30-byte
    // header, the 13-byte name and a 20-byte zip64 extra field.)
    let good = std::fs::read(fixture("mts3_small.npz")).unwrap();
    assert_eq!(&good[30..43], b"train_obs.npy");
    for at in (63..63 + 144).step_by(3) {
        let mut bad = good.clone();
        bad[at] ^= 0x04;
        let p = tmp("flipped-deflated.npz");
        std::fs::write(&p, &bad).unwrap();
        assert!(read_mts3_npz(&p, 50.0).is_err(), "byte {at} flipped loaded");
    }
}

#[test]
fn python_zipfile_agrees_that_the_flipped_archive_is_damaged() {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import zipfile"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("MTS3_REQUIRE_PYTHON").is_none(),
            "MTS3_REQUIRE_PYTHON is set but python3 was not found"
        );
        eprintln!("SKIPPED python_zipfile_agrees_that_the_flipped_archive_is_damaged: no python3");
        return;
    }
    let mut bad = std::fs::read(fixture("mts3_small_stored.npz")).unwrap();
    let (_, data, _) = stored_members(&bad)[0].clone();
    bad[data + 140] ^= 0x04;
    let p = tmp("flipped-for-python.npz");
    std::fs::write(&p, &bad).unwrap();
    let out = std::process::Command::new("python3")
        .args([
            "-c",
            "import sys, zipfile; print(zipfile.ZipFile(sys.argv[1]).testzip())",
        ])
        .arg(&p)
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "train_obs.npy");
    assert!(read_mts3_npz(&p, 50.0).is_err());
}

/// The `.npy` header of `bytes` (a whole `.npy`) with its shape replaced, padded to the same
/// length so that the data stays where it was.
fn with_shape(npy: &[u8], shape: &str) -> Vec<u8> {
    let len = usize::from(u16::from_le_bytes([npy[8], npy[9]]));
    let text = std::str::from_utf8(&npy[10..10 + len]).unwrap();
    let (head, rest) = text.split_at(text.find("'shape': (").unwrap() + 9);
    let tail = &rest[rest.find(')').unwrap() + 1..];
    let mut new = format!("{head}{shape}{}", tail.trim_end());
    assert!(new.len() < len, "the new shape must fit the padding");
    while new.len() < len - 1 {
        new.push(' ');
    }
    new.push('\n');
    let mut out = npy[..10].to_vec();
    out.extend_from_slice(new.as_bytes());
    out.extend_from_slice(&npy[10 + len..]);
    out
}

#[test]
fn sizes_a_header_claims_are_checked_before_anything_is_allocated() {
    let good = std::fs::read(fixture("array_2x3.npy")).unwrap();
    let p = tmp("claims.npy");
    for (shape, needle) in [
        // 4 PB of float32 from a 176-byte file: an abort on the allocation before.
        ("(1000000000000000,)", "claims 1000000000000000 values"),
        // A product that overflows u64: an overflow panic before.
        (
            "(4294967296, 4294967296, 2)",
            "more values than can be counted",
        ),
        // Zero values but strides that would overflow.
        (
            "(0, 4294967296, 4294967296, 4294967296)",
            "more values than can be counted",
        ),
        // Fewer or more values than the data holds.
        ("(2, 2)", "needs 32 bytes of data, the array holds 48"),
        ("(3, 3)", "needs 72 bytes of data, the array holds 48"),
        // A shape numpy never writes.
        ("(0x10, 3)", "decimal integers"),
    ] {
        std::fs::write(&p, with_shape(&good, shape)).unwrap();
        let (key, reason) = npy_reason(read_npy(&p), &p);
        assert_eq!(key, "");
        assert!(reason.contains(needle), "{shape}: {reason}");
    }
    // A header longer than the file.
    let mut b = good.clone();
    b[8..10].copy_from_slice(&60000u16.to_le_bytes());
    std::fs::write(&p, &b).unwrap();
    let (_, reason) = npy_reason(read_npy(&p), &p);
    assert!(reason.contains("header claims 60000 bytes"), "{reason}");
    // A header nested deeper than any dtype.
    let deep = format!("({}1{},)", "(".repeat(40), ")".repeat(40));
    let mut b = good[..10].to_vec();
    let text = format!("{{'descr': {deep}, 'fortran_order': False, 'shape': (6,), }}");
    let text = format!("{text}\n");
    b[8..10].copy_from_slice(&(text.len() as u16).to_le_bytes());
    b.extend_from_slice(text.as_bytes());
    b.extend_from_slice(&good[128..]);
    std::fs::write(&p, &b).unwrap();
    let (_, reason) = npy_reason(read_npy(&p), &p);
    assert!(reason.contains("nested"), "{reason}");
}

#[test]
fn an_intact_member_that_claims_a_huge_shape_is_refused_naming_its_key() {
    let mut zip = std::fs::read(fixture("mts3_small_stored.npz")).unwrap();
    let (name, data, size) = stored_members(&zip)[0].clone();
    let member = with_shape(&zip[data..data + size], "(1000000000000, 4, 2)");
    zip[data..data + size].copy_from_slice(&member);
    reseal(&mut zip, &name);
    let p = tmp("huge-member.npz");
    std::fs::write(&p, &zip).unwrap();
    let (key, reason) = npy_reason(read_mts3_npz(&p, 50.0), &p);
    assert_eq!(key, "train_obs");
    assert!(reason.contains("claims 8000000000000 values"), "{reason}");
}

#[test]
fn members_without_the_npy_suffix_are_named_not_reported_as_no_keys() {
    let mut zip = std::fs::read(fixture("mts3_small_stored.npz")).unwrap();
    // Rename every `.npy` member to `.bin` in the local headers and the central directory
    // (names are not under the CRC-32): an archive of arrays numpy would not read.
    let (from, to) = (b".npy", b".bin");
    let mut at = 0;
    while let Some(i) = zip[at..].windows(4).position(|w| w == from) {
        zip[at + i..at + i + 4].copy_from_slice(to);
        at += i + 4;
    }
    let path = tmp("no-suffix.npz");
    std::fs::write(&path, &zip).unwrap();
    let Err(e) = mts3_data::load_path(&path, &mts3_data::CsvLayout::default(), None) else {
        panic!("an archive without arrays was read");
    };
    let e = e.to_string();
    assert!(e.contains("keys: []"), "{e}");
    assert!(
        e.contains("train_obs.bin") && e.contains("without the .npy suffix"),
        "{e}"
    );
}
