//! The parts that do not come out of one source by a split: a folder per part (`train_path`,
//! `validation_path`, `test_path`), and an `.npz` in the original MTS3 layout, which brings its
//! own test part.

use std::path::Path;

use mts3_data::{PartSize, Split};

use super::{
    Located, Part, ResolvedSplit, Splits, check_seq_len, data_error, draw_sizes, exists, finish,
    into_part, load_source, plausible,
};
use crate::config::DataConfig;
use crate::error::Result;

/// `train_path` with its own `validation_path` and `test_path`, or parts drawn from it.
pub(super) fn load_folders(cfg: &DataConfig, default_seq_len: usize) -> Result<Splits> {
    let train_path = cfg.train_path.as_deref().unwrap_or(Path::new(""));
    let load_key = |key: &'static str, p: &Path| -> Result<Located> {
        exists(p)?;
        let part = into_part(load_source(cfg, p, key)?, p, key)?;
        Ok(Located {
            part,
            file: p.to_owned(),
            key: format!("[data] {key}"),
        })
    };
    let train = load_key("train_path", train_path)?;
    let validation = cfg
        .validation_path
        .as_deref()
        .map(|p| load_key("validation_path", p))
        .transpose()?;
    let test = cfg
        .test_path
        .as_deref()
        .map(|p| load_key("test_path", p))
        .transpose()?;
    for (key, part) in [("validation_path", &validation), ("test_path", &test)] {
        if let Some(p) = part
            && p.part.dims() != train.part.dims()
        {
            let ((d, a), (d0, a0)) = (p.part.dims(), train.part.dims());
            return Err(data_error(format!(
                "{key} = \"{}\" has {d} observation and {a} action channels, train_path = \"{}\" \
                 {d0} and {a0}",
                p.file.display(),
                train_path.display()
            )));
        }
    }
    let source = train_path.display().to_string();
    let (mut parts, mut how) = if validation.is_some() && test.is_some() {
        let how = format!("a folder per part: train_path = {}", train_path.display());
        let parts = Split {
            train: Some(train),
            validation: None,
            test: None,
        };
        (parts, how)
    } else {
        // The parts without a folder of their own are drawn from the training folder.
        let zero = PartSize::Count(0);
        let (v, t) = (
            if validation.is_some() {
                zero
            } else {
                cfg.validation
            },
            if test.is_some() { zero } else { cfg.test },
        );
        let what = format!("train_path = {}", train_path.display());
        draw_sizes(cfg, train.part, &what, v, t)?
    };
    if let Some(v) = validation {
        how.push_str(&format!("; validation_path = {}", v.file.display()));
        parts.validation = Some(v);
    }
    if let Some(t) = test {
        how.push_str(&format!("; test_path = {}", t.file.display()));
        parts.test = Some(t);
    }
    finish(cfg, parts, default_seq_len, source, how)
}

/// An `.npz` in the original MTS3 layout: its own test part; validation drawn from its training
/// part by `validation` with `split_seed`.
pub(super) fn load_mts3_layout(
    cfg: &DataConfig,
    npz: mts3_data::Mts3Npz,
    path: &Path,
    source: String,
) -> Result<Splits> {
    if let Some(f) = &cfg.split {
        return Err(data_error(format!(
            "split = {}: {} is an .npz in the original MTS3 layout, which holds its own test \
             part; leave out `split` (validation is drawn by `validation`)",
            f.display(),
            path.display()
        )));
    }
    check_seq_len(cfg, &npz.train, path)?;
    let what = format!("{} (its train part)", path.display());
    let train_part = Part::Windows(npz.train);
    let (parts, how) = draw_sizes(cfg, train_part, &what, cfg.validation, PartSize::Count(0))?;
    let (Some(train), Some(validation)) = (parts.train, parts.validation) else {
        return Err(data_error(format!(
            "{what}: no training or validation sequence"
        )));
    };
    let test = Located {
        part: Part::Windows(npz.test),
        file: path.to_owned(),
        key: "the file's own test part".into(),
    };
    plausible::check(
        cfg,
        &[
            plausible::Checked {
                what: "train",
                file: path,
                data: &train.part,
            },
            plausible::Checked {
                what: "validation",
                file: path,
                data: &validation.part,
            },
            plausible::Checked {
                what: "test",
                file: path,
                data: &test.part,
            },
        ],
    )?;
    let names = Split {
        train: train.part.names(),
        validation: validation.part.names(),
        test: test.part.names(),
    };
    let unwrap = |p: Part| match p {
        Part::Windows(d) => d,
        Part::Trajectories(_) => unreachable!("an .npz holds windows"),
    };
    Ok(Splits {
        train: unwrap(train.part),
        validation: unwrap(validation.part),
        test: Some(unwrap(test.part)),
        source,
        normalizer: None,
        resolved: ResolvedSplit {
            how: format!("{how}; test: the file's own test part"),
            names,
        },
    })
}
