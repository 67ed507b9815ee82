//! Channels by name: a CSV folder's headers (or `[data] channels` with units) name the channels
//! of every table, of the checkpoint and of `mts3 eval`; `eval.md` has a table of every channel's
//! RMSE per horizon bin in its unit, bins in steps and seconds, and its headline numbers are per
//! channel or normalized, never an RMSE pooled over channels of different units.

use std::path::{Path, PathBuf};

use mts3::checkpoint::Checkpoint;
use mts3::data::Channel;

use crate::program;
use program::{assert_error, bin, run, stderr, tmp, train_quiet};

/// 12 trajectories of 121 states at 10 Hz: three channels of very different scales (two angles
/// in degrees, a force in newtons) and one torque, with or without a header row in each file.
fn write_folder(dir: &Path, headers: bool) {
    for k in 0..12 {
        let d = dir.join(format!("log_{k}"));
        std::fs::create_dir_all(&d).unwrap();
        let (mut s, mut i, mut t) = (String::new(), String::new(), String::new());
        if headers {
            s.push_str("shoulder [deg],elbow [deg],grip [N]\n");
            i.push_str("torque [N m]\n");
            t.push_str("time\n");
        }
        let phase = k as f64 * 0.7;
        for step in 0..121 {
            let x = step as f64;
            let u = (0.1 * x + phase).sin();
            s.push_str(&format!(
                "{},{},{}\n",
                30.0 * (0.2 * x + phase).sin() + 5.0 * u,
                20.0 * (0.15 * x + phase).cos(),
                0.05 * (0.3 * x + phase).sin()
            ));
            if step < 120 {
                i.push_str(&format!("{u}\n"));
            }
            t.push_str(&format!("{}\n", x / 10.0));
        }
        std::fs::write(d.join("trajectory.csv"), s).unwrap();
        std::fs::write(d.join("input.csv"), i).unwrap();
        std::fs::write(d.join("time.csv"), t).unwrap();
    }
}

/// A config of a tiny two-level model on the folder `logs` next to it; `extra` goes into `[data]`.
fn config(headers: bool, extra: &str) -> String {
    format!(
        r#"
name = "arm"

[data]
path = "logs"
seq_len = 60
window_stride = 30
validation = 0.2
test = 0.2
{extra}

[data.csv]
has_headers = {headers}

[model]
latent = 4
strides = [15]
encoder_hidden = 8
control_hidden = 8
abstract_hidden = 8
decoder_hidden = 8

[train]
epochs = 2
batch_size = 8
threads = 2

[eval]
bin_width = 10
plot_sequences = 0
"#
    )
}

/// Writes the folder and the config into a fresh folder `name`, trains, returns (dir, run dir).
fn train(name: &str, headers: bool, extra: &str) -> (PathBuf, PathBuf) {
    let dir = tmp(name);
    write_folder(&dir.join("logs"), headers);
    std::fs::write(dir.join("arm.toml"), config(headers, extra)).unwrap();
    let out = dir.join("run");
    let o = train_quiet(&dir.join("arm.toml"), &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    (dir, out)
}

fn eval_json(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).unwrap()).unwrap()
}

/// Four significant digits, as the tables print them.
fn sig(x: f64) -> String {
    mts3::metrics::fmt_sig(x)
}

#[test]
fn header_names_flow_to_eval_md_the_checkpoint_and_eval() {
    let (dir, out) = train("headers", true, "");
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    // The per-channel tables name the channels with their units.
    for row in [
        "| shoulder | deg |",
        "| elbow | deg |",
        "| grip | N |",
        "| shoulder | deg | model |",
        "| grip | N | hold last |",
    ] {
        assert!(md.contains(row), "`{row}` missing in:\n{md}");
    }
    assert!(!md.contains("state_0"), "{md}");
    assert!(
        md.contains("RMSE per channel and horizon bin, in the channel's unit"),
        "{md}"
    );
    // Bins in steps and seconds at the logs' 10 Hz.
    assert!(md.contains("1–10 (0–1 s)"), "{md}");
    assert!(md.contains("21–30 (2–3 s)"), "{md}");
    assert!(md.contains("predict 30 (3 s at 10 Hz)"), "{md}");

    // The checkpoint keeps the names and units.
    let ck = Checkpoint::load(&out.join("checkpoint.safetensors")).unwrap();
    assert_eq!(
        ck.data.obs_channels,
        [
            Channel::new("shoulder", "deg"),
            Channel::new("elbow", "deg"),
            Channel::new("grip", "N"),
        ]
    );
    assert_eq!(ck.data.act_channels, [Channel::new("torque", "N m")]);

    // eval.json keeps its keys and gains the channels and the per-channel numbers.
    let j = eval_json(&out);
    let test = &j["test"];
    assert!(test["model"]["pooled"]["rmse"].is_f64());
    assert_eq!(test["channels"][2]["name"], "grip");
    assert!((test["rate_hz"].as_f64().unwrap() - 10.0).abs() < 1e-3);
    assert_eq!(
        test["model"]["rmse_per_channel_normalized"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
    assert_eq!(
        test["model"]["bins"][0]["rmse_per_channel"]
            .as_array()
            .unwrap()
            .len(),
        3
    );

    // `mts3 eval` of the checkpoint alone (no run config next to it) on headerless data names
    // the channels as the model does.
    let plain = dir.join("plain");
    write_folder(&plain, false);
    let alone = dir.join("alone");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(
        out.join("checkpoint.safetensors"),
        alone.join("arm.safetensors"),
    )
    .unwrap();
    let o = run(bin()
        .args(["eval", "--bin-width", "10", "--checkpoint"])
        .arg(alone.join("arm.safetensors"))
        .arg("--data")
        .arg(&plain));
    assert!(o.status.success(), "{}", stderr(&o));
    let printed = String::from_utf8_lossy(&o.stdout);
    assert!(printed.contains("| shoulder | deg |"), "{printed}");
    assert!(printed.contains("1–10 (0–1 s)"), "{printed}");
}

#[test]
fn the_headline_is_per_channel_or_normalized_never_a_pool_of_mixed_units() {
    let (_dir, out) = train("headline", true, "");
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    let j = eval_json(&out);
    let model = &j["test"]["model"];
    // The pool of degrees with newtons is in eval.json (its old key) but in no table.
    let pooled_raw = model["pooled"]["rmse"].as_f64().unwrap();
    assert!(
        !md.contains(&sig(pooled_raw)),
        "{} in:\n{md}",
        sig(pooled_raw)
    );
    for b in model["bins"].as_array().unwrap() {
        let raw = b["scores"]["rmse"].as_f64().unwrap();
        assert!(
            !md.contains(&format!("| {} |", sig(raw))),
            "{raw} in:\n{md}"
        );
    }
    // The first table after the heading is per channel; its pooled row is normalized.
    let first_table = md.lines().find(|l| l.starts_with('|')).unwrap();
    assert!(first_table.starts_with("| channel |"), "{md}");
    let normalized = model["pooled"]["rmse_normalized"].as_f64().unwrap();
    assert!(
        md.contains(&format!(
            "| all channels | normalized | {} |",
            sig(normalized)
        )),
        "{md}"
    );
    assert!(md.contains("RMSE (normalized)"), "{md}");
    // Each channel's RMSE in its unit is there.
    let grip = model["rmse_per_channel"][2].as_f64().unwrap();
    assert!(md.contains(&sig(grip)), "{md}");
}

#[test]
fn config_channels_name_data_without_headers_with_units() {
    let extra = r#"channels = ["shoulder", { name = "elbow", unit = "deg" }, { name = "grip", unit = "N" }]
action_channels = [{ name = "torque", unit = "N m" }]"#;
    let (_dir, out) = train("given", false, extra);
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(md.contains("| shoulder | – |"), "{md}");
    assert!(md.contains("| elbow | deg |"), "{md}");
    let ck = Checkpoint::load(&out.join("checkpoint.safetensors")).unwrap();
    assert_eq!(ck.data.obs_channels[0], Channel::new("shoulder", ""));
    assert_eq!(ck.data.obs_channels[2], Channel::new("grip", "N"));
    assert_eq!(ck.data.act_channels, [Channel::new("torque", "N m")]);
    // The run folder's config keeps the names as written, and reads back.
    let kept = std::fs::read_to_string(out.join("config.toml")).unwrap();
    let back = mts3::RunConfig::from_toml(&kept, &out.join("config.toml")).unwrap();
    let names: Vec<_> = back
        .data
        .channels
        .unwrap()
        .iter()
        .map(|c| (c.name.clone(), c.unit.clone()))
        .collect();
    assert_eq!(names[1], ("elbow".to_string(), "deg".to_string()));
    assert_eq!(names[0], ("shoulder".to_string(), String::new()));
}

#[test]
fn a_wrong_count_of_names_is_refused_naming_the_key_and_both_counts() {
    let dir = tmp("count");
    write_folder(&dir.join("logs"), false);
    std::fs::write(
        dir.join("arm.toml"),
        config(false, r#"channels = ["shoulder", "elbow"]"#),
    )
    .unwrap();
    let out = dir.join("run");
    let o = train_quiet(&dir.join("arm.toml"), &out, &[]);
    assert_error(
        &o,
        &["[data] channels", "2 names", "3 observation channels"],
    );
    assert!(
        !out.exists(),
        "nothing is written before the data is checked"
    );
}

#[test]
fn names_must_be_non_empty_and_differ() {
    let base = mts3::RunConfig::from_toml(
        &config(
            false,
            r#"channels = ["a", { name = "b", unit = "m" }, "c"]"#,
        ),
        Path::new("arm.toml"),
    )
    .unwrap();
    assert_eq!(base.data.channels.unwrap()[1].unit, "m");
    for (extra, needle) in [
        (r#"channels = ["a", "", "c"]"#, "entry 2 has an empty name"),
        (r#"channels = ["a", "b", "a"]"#, "`a` is named twice"),
        (r#"channels = []"#, "[data] channels = []"),
        (
            r#"action_channels = [{ name = "u", units = "N" }]"#,
            "unknown field `units`",
        ),
    ] {
        let e = mts3::RunConfig::from_toml(&config(false, extra), Path::new("arm.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{extra}: {e}");
        assert!(e.contains("arm.toml"), "{extra}: {e}");
    }
    // Without the keys a config serializes as before (run folders are found by its hash).
    let plain = mts3::RunConfig::from_toml(program::TINY, Path::new("tiny.toml")).unwrap();
    assert!(!plain.to_toml().unwrap().contains("channels"));
}

#[test]
fn a_checkpoint_without_channel_names_loads_with_numbered_names() {
    // The format-1 fixture covers only its tensors by a checksum, so its data description can
    // lose its channel lists and the file still loads.
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/checkpoint_v1.safetensors");
    let bytes = std::fs::read(&fixture).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let meta = &mut header["__metadata__"];
    let mut data: serde_json::Value = serde_json::from_str(meta["data"].as_str().unwrap()).unwrap();
    let obj = data.as_object_mut().unwrap();
    obj.remove("obs_channels");
    obj.remove("act_channels");
    meta["data"] = serde_json::Value::String(data.to_string());
    let head = serde_json::to_vec(&header).unwrap();
    let mut file = (head.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(&head);
    file.extend_from_slice(&bytes[8 + n..]);
    let ck = Checkpoint::from_bytes(&file, Path::new("old.safetensors")).unwrap();
    assert_eq!(ck.data.obs_channels, Channel::numbered("state", 2, ""));
    assert_eq!(ck.data.act_channels, Channel::numbered("action", 2, ""));
    // And a channel stored without a unit has none.
    let mut data: serde_json::Value =
        serde_json::from_str(header["__metadata__"]["data"].as_str().unwrap()).unwrap();
    data["obs_channels"] = serde_json::json!([{ "name": "x" }, { "name": "y" }]);
    header["__metadata__"]["data"] = serde_json::Value::String(data.to_string());
    let head = serde_json::to_vec(&header).unwrap();
    let mut file = (head.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(&head);
    file.extend_from_slice(&bytes[8 + n..]);
    let ck = Checkpoint::from_bytes(&file, Path::new("old.safetensors")).unwrap();
    assert_eq!(ck.data.obs_channels[1], Channel::new("y", ""));
}

#[test]
fn one_level_is_one_level() {
    let one = mts3::ssm::ModelConfig {
        strides: vec![],
        ..mts3::ssm::ModelConfig::default()
    };
    assert_eq!(one.describe(), "1 level");
    let two = mts3::ssm::ModelConfig {
        strides: vec![15],
        ..mts3::ssm::ModelConfig::default()
    };
    assert_eq!(two.describe(), "2 levels");
    assert_eq!(mts3::ModelSpec::Mts3(one).describe(), "MTS3, 1 level");
}
