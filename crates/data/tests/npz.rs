//! NumPy round trips and reading files written by NumPy (`tests/fixtures/make_fixtures.py`).

use std::path::PathBuf;

use mts3_data::{
    Array, Channel, DataError, Dataset, Metadata, Npz, read_dataset_npz, read_mts3_npz, read_npy,
    write_dataset_npz, write_mts3_npz, write_npy, write_npz,
};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-data-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn sample(n: usize, t: usize, seed: f32) -> Dataset {
    let meta = Metadata::new(
        vec![Channel::new("x", "m"), Channel::new("θ", "rad")],
        vec![Channel::new("u", "N m")],
        250.0,
        "round trip ünïcode",
    );
    let obs = (0..n * t * 2)
        .map(|k| (k as f32 * 0.37 + seed).sin())
        .collect();
    let act = (0..n * t).map(|k| k as f32 * 1e-3 - seed).collect();
    let targets = (0..n * t * 2)
        .map(|k| (k as f32 * 0.11).cos() * 1e6)
        .collect();
    Dataset::new(n, t, obs, act, targets, meta).unwrap()
}

#[test]
fn our_layout_round_trips_exactly() {
    let d = sample(3, 5, 0.5);
    let p = tmp("ours.npz");
    write_dataset_npz(&p, &d).unwrap();
    let back = read_dataset_npz(&p).unwrap();
    assert_eq!(back, d);
}

#[test]
fn mts3_layout_round_trips() {
    let (train, test) = (sample(4, 6, 0.0), sample(2, 6, 1.0));
    let p = tmp("mts3.npz");
    write_mts3_npz(&p, &train, &test).unwrap();
    let npz = Npz::open(&p).unwrap();
    let mut names = npz.names();
    names.sort();
    assert_eq!(
        names,
        [
            "test_act",
            "test_obs",
            "test_targets",
            "train_act",
            "train_obs",
            "train_targets"
        ]
    );
    let back = read_mts3_npz(&p, 250.0).unwrap();
    assert_eq!(back.train.obs(), train.obs());
    assert_eq!(back.train.act(), train.act());
    assert_eq!(back.test.targets(), test.targets());
    assert_eq!(back.test.obs_channels()[1].name, "obs_1");
    assert_eq!(back.test.rate_hz(), 250.0);
}

/// Element (i, t, d) of the fixture: obs = offset + 100 i + 10 t + d, act = offset + i − t/2,
/// targets = obs + 10.
fn check_fixture_part(d: &Dataset, n: usize, offset: f32) {
    assert_eq!(
        (d.n_sequences(), d.seq_len(), d.obs_dim(), d.act_dim()),
        (n, 4, 2, 1)
    );
    for i in 0..n {
        for t in 0..4 {
            for c in 0..2 {
                let o = offset + 100.0 * i as f32 + 10.0 * t as f32 + c as f32;
                assert_eq!(d.sequence_obs(i)[t * 2 + c], o);
                assert_eq!(d.sequence_targets(i)[t * 2 + c], o + 10.0);
            }
            assert_eq!(d.sequence_act(i)[t], offset + i as f32 - 0.5 * t as f32);
        }
    }
}

#[test]
fn reads_npz_written_by_numpy() {
    // Compressed, with a float64 key and a Fortran-order key.
    let m = read_mts3_npz(fixture("mts3_small.npz"), 50.0).unwrap();
    check_fixture_part(&m.train, 3, 0.0);
    check_fixture_part(&m.test, 2, 1000.0);
    // Stored (np.savez).
    let s = read_mts3_npz(fixture("mts3_small_stored.npz"), 50.0).unwrap();
    check_fixture_part(&s.train, 3, 0.0);
    check_fixture_part(&s.test, 2, 1000.0);
    // Our layout with JSON metadata written from Python.
    let ours = read_dataset_npz(fixture("ours_small.npz")).unwrap();
    check_fixture_part(&ours, 3, 0.0);
    assert_eq!(ours.act_channels()[0], Channel::new("force", "N"));
    assert_eq!(ours.rate_hz(), 100.0);
    let a = read_npy(fixture("array_2x3.npy")).unwrap();
    assert_eq!(a.shape, [2, 3]);
    assert_eq!(a.data, [0.0, 0.25, 0.5, 0.75, 1.0, 1.25]);
}

#[test]
fn npy_round_trip_and_shape_check() {
    let p = tmp("a.npy");
    let data: Vec<f32> = (0..24).map(|k| k as f32 - 3.5).collect();
    write_npy(&p, &[2, 3, 4], &data).unwrap();
    let a = read_npy(&p).unwrap();
    assert_eq!(
        (a.shape.as_slice(), a.data.as_slice()),
        (&[2, 3, 4][..], data.as_slice())
    );
    assert!(matches!(
        write_npy(&p, &[5], &data),
        Err(DataError::Shape { .. })
    ));
}

#[test]
fn bad_npz_input_names_file_and_key() {
    // Missing file.
    let e = read_mts3_npz(tmp("does-not-exist.npz"), 1.0).unwrap_err();
    assert!(matches!(e, DataError::Io { .. }), "{e}");
    // Not a zip archive.
    let p = tmp("garbage.npz");
    std::fs::write(&p, b"this is not a zip").unwrap();
    assert!(matches!(read_mts3_npz(&p, 1.0), Err(DataError::Npy { .. })));
    // Our layout lacks the MTS3 keys.
    let ours = tmp("ours-for-mts3.npz");
    write_dataset_npz(&ours, &sample(2, 3, 0.0)).unwrap();
    let e = read_mts3_npz(&ours, 1.0).unwrap_err();
    assert!(
        e.to_string().contains("train_obs") && e.to_string().contains("missing"),
        "{e}"
    );
    // Train and test may differ in T.
    let p = tmp("t-differs.npz");
    write_mts3_npz(&p, &sample(2, 3, 0.0), &sample(2, 4, 0.0)).unwrap();
    assert!(read_mts3_npz(&p, 1.0).is_ok());
    // Mismatched observation / action lengths, wrong rank, NaN: each names its key.
    let arr = |shape: &[usize]| Array {
        shape: shape.to_vec(),
        data: vec![0.5; shape.iter().product()],
    };
    let mut nan = arr(&[2, 3, 2]);
    nan.data[7] = f32::NAN;
    let (obs, act, act_long, tg, flat) = (
        arr(&[2, 3, 2]),
        arr(&[2, 3, 1]),
        arr(&[2, 4, 1]),
        arr(&[2, 3, 2]),
        arr(&[6, 2]),
    );
    let cases: [(&str, &Array, &Array, &str); 3] = [
        ("train_act", &act_long, &obs, "T = 3"),
        ("train_obs", &act, &flat, "shape [6, 2]"),
        ("train_obs", &act, &nan, "sequence 1, step 0, channel 1"),
    ];
    for (key, a, o, needle) in cases {
        let p = tmp("bad.npz");
        write_npz(
            &p,
            &[
                ("train_obs", o),
                ("train_act", a),
                ("train_targets", &tg),
                ("test_obs", &obs),
                ("test_act", &act),
                ("test_targets", &tg),
            ],
        )
        .unwrap();
        let e = read_mts3_npz(&p, 1.0).unwrap_err().to_string();
        assert!(e.contains(&format!("`{key}`")) && e.contains(needle), "{e}");
        assert!(e.contains("bad.npz"), "{e}");
    }
    // Bad rate.
    let e = read_mts3_npz(fixture("mts3_small.npz"), -1.0).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::InvalidParam {
                name: "rate_hz",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn load_path_tells_the_layouts_apart() {
    use mts3_data::{CsvLayout, Loaded, load_path};
    let layout = CsvLayout::default();
    assert!(matches!(
        load_path(fixture("ours_small.npz"), &layout, None).unwrap(),
        Loaded::Dataset(_)
    ));
    assert!(matches!(
        load_path(fixture("mts3_small.npz"), &layout, Some(50.0)).unwrap(),
        Loaded::Mts3(_)
    ));
    let e = load_path(fixture("mts3_small.npz"), &layout, None).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::InvalidParam {
                name: "rate_hz",
                ..
            }
        ),
        "{e}"
    );
    let p = tmp("other.npz");
    let a = Array {
        shape: vec![2],
        data: vec![1.0, 2.0],
    };
    write_npz(&p, &[("weights", &a)]).unwrap();
    let e = load_path(&p, &layout, None).unwrap_err().to_string();
    assert!(e.contains("weights"), "{e}");
    assert!(matches!(
        load_path(tmp("absent.npz"), &layout, None),
        Err(DataError::Io { .. })
    ));
}

/// A version-1.0 `.npy` of `descr` (e.g. `<i8`), 1-D, with the little-endian `data` bytes.
fn raw_npy(descr: &str, n: usize, data: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({n},), }}");
    // Magic (6) + version (2) + length (2) + header + '\n', padded to a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

#[test]
fn integers_float32_cannot_hold_and_float64_beyond_its_range_are_refused_by_index() {
    let ints = |v: &[i64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let ok = tmp("ints-ok.npy");
    std::fs::write(&ok, raw_npy("<i8", 3, &ints(&[-3, 0, 1 << 24]))).unwrap();
    assert_eq!(read_npy(&ok).unwrap().data, vec![-3.0, 0.0, 16_777_216.0]);
    let huge = tmp("ints-huge.npy");
    std::fs::write(&huge, raw_npy("<i8", 3, &ints(&[1, 1 << 62, 2]))).unwrap();
    let e = read_npy(&huge).unwrap_err().to_string();
    assert!(
        e.contains("value 1") && e.contains("4611686018427387904") && e.contains("2^24"),
        "{e}"
    );
    let floats: Vec<u8> = [1.0f64, 1e300]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let wide = tmp("f64-wide.npy");
    std::fs::write(&wide, raw_npy("<f8", 2, &floats)).unwrap();
    let e = read_npy(&wide).unwrap_err().to_string();
    assert!(
        e.contains("value 1") && e.contains("float32's range"),
        "{e}"
    );
}
