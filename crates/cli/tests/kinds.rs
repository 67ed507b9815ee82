//! Every `[model] kind` through the `mts3` program: `train` (stopped part-way), `resume` (the
//! same checkpoint bytes as an uninterrupted run), `eval`, `predict`, the checkpoint's recorded
//! kind, and `compare` of all kinds on one test split; and the `[model]` section's parsing of
//! kinds (unknown kinds, keys of another kind, round trips).

use std::path::Path;
use std::process::Output;

use mts3::network::{KINDS, ModelSpec, display_name};
use mts3::{Model, RunConfig};

use crate::program;
use program::{bin, run, stderr, tmp};

/// Tiny settings of every kind (seconds in the dev profile), all with the window H = 15.
fn model_section(kind: &str) -> &'static str {
    match kind {
        "mts3" => {
            "latent = 4\nstrides = [15]\nencoder_hidden = 8\ncontrol_hidden = 8\n\
             abstract_hidden = 8\ndecoder_hidden = 8\n"
        }
        "lstm" | "gru" => {
            "window = 15\nencoder_hidden = 8\nlatent_obs = 4\nlatent_state = 8\ndecoder_hidden = 8\n"
        }
        "rkn" => {
            "window = 15\nlatent = 4\nbases = 4\nencoder_hidden = 8\ncontrol_hidden = 8\n\
             decoder_hidden = 8\n"
        }
        "hip-rssm" => {
            "window = 15\nlatent = 4\nbases = 4\nencoder_hidden = 8\ncontrol_hidden = 8\n\
             decoder_hidden = 8\ntask_hidden = 8\n"
        }
        "ar-transformer" => "window = 15\nembed = 8\nlayers = 1\nheads = 2\nff_hidden = 16\n",
        "multi-transformer" => {
            "window = 15\nembed = 8\nencoder_layers = 1\ndecoder_layers = 1\nheads = 2\n\
             ff_hidden = 16\nhead_hidden = 8\n"
        }
        other => panic!("no tiny settings for kind {other}"),
    }
}

fn config(kind: &str) -> String {
    format!(
        "name = \"tiny-{kind}\"\n\n[data]\nsimulator = \"switching-lds\"\ntrajectories = 12\n\
         trajectory_steps = 120\nseq_len = 60\nwindow_stride = 30\nvalidation = 0.2\ntest = 0.2\n\n\
         [model]\nkind = \"{kind}\"\n{}\n[train]\nepochs = 2\nbatch_size = 8\nthreads = 2\n\n\
         [eval]\nbin_width = 10\n",
        model_section(kind)
    )
}

fn train(cfg: &Path, out: &Path, stop_after: Option<&str>) -> Output {
    let mut cmd = bin();
    cmd.args(["train", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .arg("--quiet");
    if let Some(n) = stop_after {
        cmd.args(["--stop-after", n]);
    }
    run(&mut cmd)
}

#[test]
fn every_kind_trains_resumes_evaluates_predicts_and_is_compared() {
    let dir = tmp("flow");
    let ctx: String = (0..15)
        .map(|t| format!("{},0.5\n", t as f32 * 0.01))
        .collect();
    let act: String = (0..30)
        .map(|t| format!("{},0.0\n", (t as f32 * 0.3).sin()))
        .collect();
    std::fs::write(dir.join("ctx.csv"), ctx).unwrap();
    std::fs::write(dir.join("act.csv"), act).unwrap();
    let mut runs = Vec::new();
    for kind in KINDS {
        let cfg = dir.join(format!("{kind}.toml"));
        std::fs::write(&cfg, config(kind)).unwrap();

        // Uninterrupted, and stopped after one epoch then resumed: the same checkpoint.
        let full = dir.join(format!("{kind}-full"));
        let o = train(&cfg, &full, None);
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        let part = dir.join(format!("{kind}-part"));
        let o = train(&cfg, &part, Some("1"));
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("mts3 resume"),
            "{kind}"
        );
        let o = run(bin().arg("resume").arg(&part).arg("--quiet"));
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        let ckpt = full.join("checkpoint.safetensors");
        assert!(
            std::fs::read(&ckpt).unwrap()
                == std::fs::read(part.join("checkpoint.safetensors")).unwrap(),
            "{kind}: the resumed run's checkpoint differs from the uninterrupted one's"
        );
        let eval_md = std::fs::read_to_string(full.join("eval.md")).unwrap();
        assert!(eval_md.contains(display_name(kind)), "{kind}: {eval_md}");
        assert!(full.join("prediction.png").is_file(), "{kind}");

        // The checkpoint rebuilds a model of its kind.
        let model = Model::load(&ckpt).unwrap();
        assert_eq!(model.forecaster().kind(), *kind);
        assert_eq!(model.mts3().is_some(), *kind == "mts3");

        // The saved checkpoint scores exactly as the trained model did (a round trip of every
        // parameter and of the normalizer).
        let o = run(bin()
            .args(["eval", "--bin-width", "10", "--checkpoint"])
            .arg(&ckpt));
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        let tables = |s: &str| -> Vec<String> {
            s.lines()
                .filter(|l| l.starts_with('|'))
                .map(str::to_string)
                .collect()
        };
        assert!(out.contains("| horizon steps |"), "{kind}: {out}");
        assert_eq!(
            tables(&out),
            tables(&eval_md),
            "{kind}: eval of the checkpoint"
        );

        let npz = dir.join(format!("{kind}-pred.npz"));
        let o = run(bin()
            .args(["predict", "--checkpoint"])
            .arg(&ckpt)
            .arg("--context")
            .arg(dir.join("ctx.csv"))
            .arg("--actions")
            .arg(dir.join("act.csv"))
            .arg("--out")
            .arg(&npz));
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        let mut z = mts3::data::Npz::open(&npz).unwrap();
        let var = z.array("var").unwrap();
        assert_eq!(var.shape, vec![1, 16, 2], "{kind}");
        assert!(var.data.iter().all(|v| *v > 0.0 && v.is_finite()), "{kind}");
        runs.push(full);
    }

    // All kinds on the first run's test split, in one table and one figure.
    let out = dir.join("compare");
    let o = run(bin()
        .arg("compare")
        .args(&runs)
        .arg("--out")
        .arg(&out)
        .args(["--bin-width", "10"]));
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    for kind in KINDS {
        assert!(
            md.contains(&format!("| {} | {kind} |", display_name(kind))),
            "{md}"
        );
    }
    assert!(md.contains("| hold last observation |"), "{md}");
    for f in [
        "compare.json",
        "prediction.png",
        "prediction.svg",
        "horizon-rmse.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }

    // Models that would observe different contexts are not compared.
    let other = dir.join("lstm-h10.toml");
    std::fs::write(&other, config("lstm").replace("window = 15", "window = 10")).unwrap();
    let h10 = dir.join("lstm-h10");
    let o = train(&other, &h10, None);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(bin()
        .arg("compare")
        .arg(&runs[0])
        .arg(&h10)
        .arg("--out")
        .arg(dir.join("bad")));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("H = 10"), "{}", stderr(&o));
    assert!(
        !dir.join("bad").exists(),
        "a refused compare writes nothing"
    );
    // A folder that holds no finished run is named, and nothing is written.
    let o = run(bin()
        .arg("compare")
        .arg(&runs[0])
        .arg(dir.join("no-such-run"))
        .arg("--out")
        .arg(dir.join("bad")));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no-such-run"), "{}", stderr(&o));
    assert!(
        !dir.join("bad").exists(),
        "a refused compare writes nothing"
    );
    // The streaming filter runs MTS3 only, and says so for a baseline's checkpoint.
    let lstm = Model::load(&runs[3].join("checkpoint.safetensors")).unwrap();
    assert_eq!(lstm.forecaster().kind(), "lstm");
    let e = lstm.filter().unwrap_err().to_string();
    assert!(e.contains("streaming filter") && e.contains("lstm"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_model_section_names_its_kind() {
    let parse = |model: &str| {
        RunConfig::from_toml(
            &format!("[data]\nsimulator = \"switching-lds\"\n[model]\n{model}"),
            Path::new("run.toml"),
        )
    };
    // No kind: MTS3, as before there were kinds.
    assert_eq!(parse("latent = 4\n").unwrap().model.kind(), "mts3");
    let e = parse("kind = \"rnn\"\n").unwrap_err().to_string();
    assert!(e.contains("rnn") && e.contains("hip-rssm"), "{e}");
    let e = parse("kind = 5\n").unwrap_err().to_string();
    assert!(e.contains("kind"), "{e}");
    // A key of another kind is refused, naming it.
    let e = parse("kind = \"lstm\"\nstrides = [15]\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("strides"), "{e}");
    let e = parse("kind = \"gru\"\ncell = \"lstm\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("cell"), "{e}");
    let e = parse("kind = \"rkn\"\nbases = 0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("bases"), "{e}");
    // Every kind's config survives the run folder's config.toml.
    for kind in KINDS {
        let cfg = RunConfig::from_toml(&config(kind), Path::new("run.toml")).unwrap();
        assert_eq!(cfg.model.kind(), *kind);
        let back = RunConfig::from_toml(&cfg.to_toml().unwrap(), Path::new("run.toml")).unwrap();
        assert_eq!(back, cfg, "{kind}");
        // A preset of each kind has the preset's window.
        let p = mts3::train::preset("schunk").unwrap();
        let spec = ModelSpec::for_preset(kind, &p).unwrap();
        assert_eq!(spec.kind(), *kind);
        assert_eq!(spec.window(), 75, "{kind}");
        spec.check().unwrap();
    }
    let cfg = RunConfig::from_preset_kind("switching-lds", None, "gru").unwrap();
    assert_eq!(cfg.model.kind(), "gru");
    // The learning rate: appendix E's where it gives one, else the sweep's, else MTS3's 3e-3.
    let lr = |d: &str, k: &str| RunConfig::from_preset_kind(d, None, k).unwrap().train.lr;
    assert_eq!(lr("maze2d", "gru"), 1e-3);
    assert_eq!(lr("payload-arm", "rkn"), 1e-2);
    assert_eq!(lr("switching-lds", "hip-rssm"), 3e-3);
    assert_eq!(lr("wheeled-terrain", "rkn"), 3e-3);
    assert_eq!(lr("switching-lds", "mts3"), 3e-3);
    for (kind, dataset, rate) in mts3::network::SWEPT_LR {
        let spec = ModelSpec::for_preset(kind, &mts3::train::preset(dataset).unwrap()).unwrap();
        assert_eq!(
            spec.paper_lr(dataset),
            None,
            "{kind} on {dataset}: appendix E has one"
        );
        assert_eq!(spec.swept_lr(dataset), Some(*rate));
    }
    let e = RunConfig::from_preset_kind("switching-lds", None, "tcn")
        .unwrap_err()
        .to_string();
    assert!(e.contains("tcn") && e.contains("lstm"), "{e}");
}

#[test]
fn docs_configs_lists_every_key_of_every_kind_with_its_default() {
    let doc = include_str!("../../../docs/configs.md");
    let kinds_at = doc.find("## Model kinds").expect("a Model kinds section");
    let mut documented = Vec::new();
    let mut rest = &doc[kinds_at..];
    while let Some(start) = rest.find("```toml\n") {
        let body = &rest[start + 8..];
        let end = body.find("```").unwrap();
        let block = &body[..end];
        rest = &body[end + 3..];
        let cfg = RunConfig::from_toml(
            &format!("[data]\nsimulator = \"switching-lds\"\n{block}"),
            Path::new("docs/configs.md"),
        )
        .unwrap_or_else(|e| panic!("{e}\n{block}"));
        let kind = cfg.model.kind();
        // Its defaults as a user's config gets them (`stable_transitions = true` where the kind
        // has it, unlike the struct's default, the paper's model).
        let default = RunConfig::from_toml(
            &format!("[data]\nsimulator = \"switching-lds\"\n[model]\nkind = \"{kind}\"\n"),
            Path::new("defaults.toml"),
        )
        .unwrap()
        .model;
        let mut paper = default.clone();
        if let Some(stable) = paper.stable_transitions_mut() {
            *stable = false;
        }
        assert_eq!(
            paper,
            ModelSpec::from_json(kind, serde_json::json!({})).unwrap()
        );
        assert_eq!(
            cfg.model, default,
            "docs/configs.md [model] of {kind} = its defaults"
        );
        for key in default.fields_json().unwrap().as_object().unwrap().keys() {
            assert!(
                block.contains(&format!("\n{key} = ")),
                "docs/configs.md does not document `{key}` of {kind}"
            );
        }
        documented.push(kind);
    }
    for kind in KINDS.iter().filter(|k| **k != "mts3" && **k != "gru") {
        assert!(
            documented.contains(kind),
            "{kind} has no block in docs/configs.md"
        );
    }
}
