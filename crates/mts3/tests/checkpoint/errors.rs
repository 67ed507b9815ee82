//! Every kind of corruption, a training state of another model, and a failed write: each an
//! `Error::Checkpoint` (or `Error::Io`) that says what is wrong, and no file half written.

use mts3::Error;
use mts3::checkpoint::{Checkpoint, load_train_state, save_train_state};
use mts3::ssm::Mts3;
use mts3::train::Training;
use mts3::train::{Forecaster, TrainConfig};
use safetensors::Dtype;

use super::support::*;

#[test]
fn every_corruption_is_a_checkpoint_error_that_says_what() {
    let dir = Folder::new("corrupt");
    let (ck, _) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    let good = ck.to_bytes(&path).unwrap();
    let load = |bytes: &[u8]| Checkpoint::from_bytes(bytes, &path);
    load(&good).unwrap();

    // Truncated anywhere, or empty.
    for len in [0, 4, 8, 20, good.len() / 2, good.len() - 1] {
        let r = reason(load(&good[..len]));
        assert!(r.contains("not a readable safetensors file"), "{len}: {r}");
    }
    // Garbage appended.
    let mut longer = good.clone();
    longer.extend_from_slice(b"garbage");
    assert!(reason(load(&longer)).contains("not a readable safetensors file"));

    // Any byte of the header flipped: it is ASCII JSON, so a flipped byte is invalid UTF-8.
    let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    for at in (8..8 + n).step_by(13) {
        let mut b = good.clone();
        b[at] ^= 0xff;
        reason(load(&b));
    }
    // The header's length field changed.
    let mut b = good.clone();
    b[0] ^= 0x01;
    assert!(reason(load(&b)).contains("not a readable safetensors file"));

    // A flipped byte of tensor data: the checksum.
    let mut b = good.clone();
    let last = b.len() - 3;
    b[last] ^= 0x10;
    let r = reason(load(&b));
    assert!(r.contains("file damaged: metadata `checksum`"), "{r}");

    // Below, files whose content is wrong but whose checksum fits it (`sealed`): what another
    // tool, or a hand, could write.

    // A tensor removed, added, or of another dtype or shape.
    let mut p = Parts::of(&good);
    p.tensors.retain(|t| t.0 != "fast.A");
    let r = reason(load(&p.sealed()));
    assert!(r.contains("tensor `fast.A` (F32 [6, 6]) missing"), "{r}");

    let mut p = Parts::of(&good);
    p.tensors
        .push(("extra.weight".into(), Dtype::F32, vec![1, 2], vec![0; 8]));
    let r = reason(load(&p.sealed()));
    assert!(
        r.contains("unexpected tensor(s), e.g. `extra.weight`"),
        "{r}"
    );

    let mut p = Parts::of(&good);
    let t = p.tensor("fast.A");
    t.1 = Dtype::F64;
    t.2 = vec![6, 3];
    let r = reason(load(&p.sealed()));
    assert!(
        r.contains("tensor `fast.A`: dtype F64, expected F32"),
        "{r}"
    );

    let mut p = Parts::of(&good);
    p.tensor("fast.A").2 = vec![4, 9];
    let r = reason(load(&p.sealed()));
    assert!(
        r.contains("tensor `fast.A`: shape [4, 9], expected [6, 6]"),
        "{r}"
    );

    // A non-finite value.
    let mut p = Parts::of(&good);
    p.tensor("fast.A").3[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    let r = reason(load(&p.sealed()));
    assert!(r.contains("tensor `fast.A`: value 1 is NaN"), "{r}");

    // The tensors of a model with latent size 3 under a config that says 4.
    let (other, _) = checkpoint(4, 7);
    let mut p = Parts::of(&good);
    p.meta.insert(
        "model_config".into(),
        serde_json::to_string(other.model.as_mts3().unwrap().config().as_config()).unwrap(),
    );
    let r = reason(load(&p.sealed()));
    assert!(
        r.contains("`latent` is 4, so tensor `fast.A` must be [8, 8]") && r.contains("[6, 6]"),
        "{r}"
    );

    // Metadata: none at all, a key missing, unparsable JSON, another format, a newer version.
    let r = reason(load(&Parts::of(&good).bytes(false)));
    assert!(r.contains("no `__metadata__`"), "{r}");
    let mut p = Parts::of(&good);
    p.meta.remove("data");
    let r = reason(load(&p.sealed()));
    assert!(r.contains("metadata key `data` missing"), "{r}");
    let mut p = Parts::of(&good);
    p.meta.insert("normalizer".into(), "{\"obs\": [1, 2".into());
    let r = reason(load(&p.sealed()));
    assert!(
        r.contains("metadata `normalizer` is not a normalizer in JSON"),
        "{r}"
    );
    let mut p = Parts::of(&good);
    p.meta.insert("format".into(), "pytorch".into());
    let r = reason(load(&p.sealed()));
    assert!(
        r.contains("`format` is \"pytorch\", expected \"mts3-checkpoint\""),
        "{r}"
    );
    for v in ["3", "x", "0"] {
        let mut p = Parts::of(&good);
        p.meta.insert("format_version".into(), v.into());
        let r = reason(load(&p.sealed()));
        assert!(r.contains("format_version"), "{v}: {r}");
    }
    let mut p = Parts::of(&good);
    p.meta.insert("format_version".into(), "3".into());
    assert!(reason(load(&p.sealed())).contains("upgrade mts3"));

    // A normalizer of other channel counts than the model.
    let mut p = Parts::of(&good);
    let mut norm = ck.normalizer.clone();
    norm.obs.mean.pop();
    p.meta
        .insert("normalizer".into(), serde_json::to_string(&norm).unwrap());
    let r = reason(load(&p.sealed()));
    assert!(r.contains("normalizer.obs"), "{r}");

    // Another crate version of the same format version loads, and says so.
    let mut p = Parts::of(&good);
    p.meta.insert("crate_version".into(), "0.0.1".into());
    assert_eq!(load(&p.sealed()).unwrap().crate_version, "0.0.1");

    // A training state is not a checkpoint, and the other way round.
    let (mut m, data) = (
        Mts3::<f32>::new(ck.model.as_mts3().unwrap().config().clone(), 1).unwrap(),
        checkpoint(3, 7).1,
    );
    let tc = TrainConfig {
        epochs: 1,
        batch_size: 2,
        threads: 1,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &data, &data, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    let state_path = dir.join("train-state.safetensors");
    save_train_state(&state_path, &run.state(&m).unwrap()).unwrap();
    let r = reason(Checkpoint::load(&state_path));
    assert!(
        r.contains("a training state: load it with `load_train_state`"),
        "{r}"
    );
    std::fs::write(&path, &good).unwrap();
    match load_train_state(&path, &m) {
        Err(Error::Checkpoint { reason, .. }) => {
            assert!(reason.contains("expected \"mts3-train-state\""), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    // A file that does not exist is an I/O error naming it.
    match Checkpoint::load(&dir.join("missing.safetensors")) {
        Err(Error::Io { path, .. }) => assert!(path.ends_with("missing.safetensors")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_training_state_of_another_model_is_refused() {
    let dir = Folder::new("state");
    let (ck, data) = checkpoint(3, 7);
    let mut m = ck.model;
    let tc = TrainConfig {
        epochs: 2,
        batch_size: 2,
        threads: 2,
        ..TrainConfig::default()
    };
    let mut run = Training::new(&m, &data, &data, &tc).unwrap();
    run.run_epoch(&mut m).unwrap();
    let state = run.state(&m).unwrap();
    let path = dir.join("train-state.safetensors");
    save_train_state(&path, &state).unwrap();
    assert_eq!(load_train_state(&path, &m).unwrap(), state);

    // Latent 4 where latent 3 was trained.
    let (other, _) = checkpoint(4, 7);
    match load_train_state(&path, &other.model) {
        Err(Error::Checkpoint { reason, .. }) => {
            assert!(
                reason.contains("tensor `params/") && reason.contains("shape"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    // A moment tensor removed.
    let good = std::fs::read(&path).unwrap();
    let mut p = Parts::of(&good);
    p.tensors.retain(|t| t.0 != "adam_v/fast.A");
    std::fs::write(&path, p.sealed()).unwrap();
    match load_train_state(&path, &m) {
        Err(Error::Checkpoint { reason, .. }) => {
            assert!(
                reason.contains("tensor `adam_v/fast.A` (F32 [6, 6]) missing"),
                "{reason}"
            )
        }
        other => panic!("{other:?}"),
    }
    // Progress that does not fit the tensors.
    let mut p = Parts::of(&good);
    let mut progress = state.progress.clone();
    progress.epoch = 5;
    p.meta.insert(
        "train_progress".into(),
        serde_json::to_string(&progress).unwrap(),
    );
    std::fs::write(&path, p.sealed()).unwrap();
    assert!(matches!(
        load_train_state(&path, &m),
        Err(Error::Checkpoint { .. })
    ));
}

#[test]
fn a_failed_write_leaves_the_old_file_and_no_temporary_file() {
    let dir = Folder::new("atomic");
    let (ck, _) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let old = std::fs::read(&path).unwrap();
    let (newer, _) = checkpoint(3, 8);

    // Into a folder that does not exist, or below a file.
    for bad in [
        dir.join("missing/checkpoint.safetensors"),
        path.join("x.safetensors"),
    ] {
        assert!(matches!(newer.save(&bad), Err(Error::Io { .. })), "{bad:?}");
    }
    // Over a folder: the temporary file is written, the rename fails, the temporary file goes.
    std::fs::create_dir(dir.join("taken")).unwrap();
    assert!(matches!(
        newer.save(&dir.join("taken")),
        Err(Error::Io { .. })
    ));
    // A checkpoint that must not be written (a non-finite parameter) fails before writing.
    let mut broken = checkpoint(3, 9).0;
    let id = broken.model.store().ids().next().unwrap();
    broken
        .model
        .store_mut()
        .value_mut(id)
        .unwrap()
        .as_mut_slice()[0] = f32::INFINITY;
    match broken.save(&path) {
        Err(Error::Checkpoint { reason, .. }) => assert!(reason.contains("refusing"), "{reason}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(std::fs::read(&path).unwrap(), old);
    assert_eq!(dir.files(), ["checkpoint.safetensors", "taken"]);

    // A read-only folder (not for root, whom permissions do not stop).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let ro = Folder::new("readonly");
        let p = ro.join("checkpoint.safetensors");
        ck.save(&p).unwrap();
        std::fs::set_permissions(&ro.0, std::fs::Permissions::from_mode(0o555)).unwrap();
        if std::fs::File::create(ro.join("probe")).is_ok() {
            println!("note: running as root, the read-only folder case is skipped");
            let _ = std::fs::remove_file(ro.join("probe"));
        } else {
            assert!(matches!(newer.save(&p), Err(Error::Io { .. })));
            assert_eq!(std::fs::read(&p).unwrap(), old);
            assert_eq!(ro.files(), ["checkpoint.safetensors"]);
        }
        std::fs::set_permissions(&ro.0, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
}

/// A variance calibration that does not fit the model (another channel count, a scale outside
/// its range) is refused when a file holding one is loaded and when it is set, naming what is
/// wrong; a refused set leaves the model without it and the file on disk as it was.
#[test]
fn a_calibration_that_does_not_fit_is_refused() {
    let dir = Folder::new("calibration");
    let (mut ck, _) = checkpoint(3, 7);
    let path = dir.join("checkpoint.safetensors");
    ck.save(&path).unwrap();
    let saved = std::fs::read(&path).unwrap();
    let d = ck.model.forecaster().obs_dim();
    let calibration = |scale: Vec<f64>| mts3::metrics::VarianceCalibration {
        variance_scale: scale,
        fitted_on: "a test".into(),
        nll: (1.0, 0.5),
        coverage_levels: vec![0.9],
        coverage: (vec![0.5], vec![0.9]),
    };
    let mut model = mts3::Model::load(&path).unwrap();
    for bad in [vec![1.0; d + 1], vec![1e9; d], vec![0.0; d]] {
        ck.calibration = Some(calibration(bad.clone()));
        let bytes = ck.to_bytes(&path).unwrap();
        let r = reason(Checkpoint::from_bytes(&bytes, &path));
        assert!(
            r.contains("metadata `calibration`") && r.contains("variance scales"),
            "{r}"
        );

        let e = model
            .set_calibration(Some(calibration(bad)))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("variance scales") && e.contains("channels"),
            "{e}"
        );
        assert!(
            model.calibration().is_none(),
            "a refused calibration is not kept"
        );
    }
    assert_eq!(std::fs::read(&path).unwrap(), saved);
}
