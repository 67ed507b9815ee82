//! Run configurations: defaults are the paper's, unknown keys and bad values are refused with
//! the key's name, and a config survives a round trip through TOML.

use std::path::Path;

use mts3::config::RunConfig;

fn parse(text: &str) -> mts3::Result<RunConfig> {
    RunConfig::from_toml(text, Path::new("run.toml"))
}

fn err(text: &str) -> String {
    parse(text)
        .expect_err("config should be refused")
        .to_string()
}

#[test]
fn a_minimal_config_takes_the_papers_defaults() {
    let cfg = parse("[data]\nsimulator = \"switching-lds\"\nseq_len = 300\n").unwrap();
    assert_eq!(cfg.model.as_mts3().unwrap().latent, 30);
    assert_eq!(cfg.model.as_mts3().unwrap().strides, vec![75]);
    assert_eq!(cfg.model.as_mts3().unwrap().encoder_hidden, 120);
    assert_eq!(cfg.model.as_mts3().unwrap().abstract_hidden, 240);
    assert_eq!(cfg.train.lr, 3e-3);
    assert_eq!(cfg.train.clip_norm, 5.0);
    assert_eq!(cfg.train.step_observed, 0.85);
    assert_eq!(cfg.eval.coverage_levels, vec![0.5, 0.9, 0.95]);
    assert_eq!(cfg.title(), "switching-lds");
}

#[test]
fn unknown_keys_are_refused_with_their_name() {
    let e = err("[data]\nsimulator = \"switching-lds\"\nsequence_length = 300\n");
    assert!(e.contains("sequence_length"), "{e}");
    assert!(e.contains("run.toml"), "{e}");
    let e = err("[data]\nsimulator = \"switching-lds\"\n[model]\nlatnt = 4\n");
    assert!(e.contains("latnt"), "{e}");
    let e = err("[data]\nsimulator = \"switching-lds\"\n[train]\nlearning_rate = 0.1\n");
    assert!(e.contains("learning_rate"), "{e}");
    let e = err("[data]\nsimulator = \"switching-lds\"\n[model.compat]\ntask_posteriors = true\n");
    assert!(e.contains("task_posteriors"), "{e}");
    let e = err("[data]\nsimulator = \"switching-lds\"\n[plots]\n");
    assert!(e.contains("plots"), "{e}");
}

#[test]
fn bad_values_name_the_key() {
    let e = err("[data]\nsimulator = \"no-such-sim\"\n");
    assert!(
        e.contains("no-such-sim") && e.contains("switching-lds"),
        "{e}"
    );
    let e = err("[data]\n");
    assert!(e.contains("simulator") && e.contains("path"), "{e}");
    let e = err("[data]\nsimulator = \"maze2d\"\npath = \"x.npz\"\n");
    assert!(e.contains("not both"), "{e}");
    let e = err("[data]\nsimulator = \"maze2d\"\nseq_len = 100\n[model]\nstrides = [30]\n");
    assert!(e.contains("seq_len") && e.contains("30"), "{e}");
    let e = err("[data]\nsimulator = \"maze2d\"\n[model]\nstrides = [30, 45]\n");
    assert!(e.contains("strides"), "{e}");
    let e = err("[data]\nsimulator = \"maze2d\"\nvalidation = 1.5\n");
    assert!(e.contains("validation"), "{e}");
    let e = err("[data]\nsimulator = \"maze2d\"\n[model]\nlatent = \"big\"\n");
    assert!(e.contains("latent") || e.contains("line 4"), "{e}");
    let e = err("[data]\nsimulator = \"maze2d\"\n[eval]\ncoverage_levels = [0.5, 1.2]\n");
    assert!(e.contains("coverage_levels"), "{e}");
}

#[test]
fn configs_round_trip_through_toml() {
    let mut cfg = RunConfig::from_preset("maze2d", None).unwrap();
    cfg.mts3_mut().unwrap().compat.task_posterior = true;
    cfg.train.time_budget_s = 12.5;
    let text = cfg.to_toml().unwrap();
    let back = parse(&text).unwrap();
    assert_eq!(back, cfg);
}

#[test]
fn presets_without_built_in_data_need_a_path() {
    let e = RunConfig::from_preset("schunk", None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--data"), "{e}");
    let e = RunConfig::from_preset("no-such-preset", None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown preset"), "{e}");
    let cfg = RunConfig::from_preset("schunk", Some("data/schunk".into())).unwrap();
    assert_eq!(cfg.data.seq_len, 450);
    assert_eq!(cfg.model.as_mts3().unwrap().strides, vec![75]);
}

#[test]
fn relative_data_paths_are_relative_to_the_config_file() {
    let cfg = RunConfig::from_toml("[data]\npath = \"logs\"\n", Path::new("exp/run.toml")).unwrap();
    assert_eq!(cfg.data.path.as_deref(), Some(Path::new("exp/logs")));
}

#[test]
fn the_documented_config_parses_and_lists_every_default() {
    let doc = include_str!("../../../docs/configs.md");
    let start = doc.find("```toml\n").expect("a toml block") + 8;
    let end = start + doc[start..].find("```").unwrap();
    let cfg = parse(&doc[start..end]).unwrap();
    let defaults =
        RunConfig::from_toml("[data]\npath = \"logs\"\n", Path::new("run.toml")).unwrap();
    assert_eq!(
        cfg.model, defaults.model,
        "docs/configs.md [model] = the defaults"
    );
    assert_eq!(
        cfg.train, defaults.train,
        "docs/configs.md [train] = the defaults"
    );
    assert_eq!(
        cfg.eval, defaults.eval,
        "docs/configs.md [eval] = the defaults"
    );
    assert_eq!(cfg.data.csv, defaults.data.csv);
    // Every key of the defaults appears in the documented block.
    let block = &doc[start..end];
    let text = defaults.to_toml().unwrap();
    for line in text.lines() {
        if let Some((key, _)) = line.split_once(" = ") {
            assert!(
                block.contains(&format!("{key} = ")) || block.contains(&format!("# {key} = ")),
                "docs/configs.md does not document `{key}`"
            );
        }
    }
}

#[test]
fn the_readme_config_parses() {
    let doc = include_str!("../../../README.md");
    let start = doc.find("```toml\n").expect("a toml block") + 8;
    let end = start + doc[start..].find("```").unwrap();
    let cfg = parse(&doc[start..end]).unwrap();
    assert_eq!(cfg.model.as_mts3().unwrap().strides, vec![30]);
    assert_eq!(cfg.data.seq_len, 300);
    // A time budget alone: no epoch limit.
    assert_eq!((cfg.train.epochs, cfg.train.time_budget_s), (0, 1800.0));
    assert!(cfg.run.out.is_some() && cfg.data.split.is_some());
}

/// The keys a section accepts, as serde lists them when it refuses an unknown one
/// (`unknown field `zz`, expected one of `a`, `b`` or `expected `a``): the config types
/// themselves, skipped-when-default keys included.
fn accepted_keys(text: &str) -> Vec<String> {
    let e = RunConfig::from_toml(text, Path::new("probe.toml"))
        .unwrap_err()
        .to_string();
    let list = e
        .split_once("expected ")
        .unwrap_or_else(|| panic!("no key list in: {e}"))
        .1;
    let list = list.split(" (line").next().unwrap();
    let list = list.split(['\n', '(']).next().unwrap();
    let list = list.split(" in `").next().unwrap().trim();
    list.trim_start_matches("one of ")
        .split(", ")
        .map(|k| k.trim_matches('`').to_string())
        .collect()
}

/// docs/configs.md's block documents every key that exists (given, or commented out as
/// `# key = `) and no key that does not: each section's keys are read from the config types'
/// own refusal of an unknown key, and every commented-out key is uncommented and parsed.
#[test]
fn docs_configs_documents_exactly_the_keys_of_the_config_types() {
    let doc = include_str!("../../../docs/configs.md");
    let start = doc.find("```toml\n").expect("a toml block") + 8;
    let end = start + doc[start..].find("```").unwrap();
    let block = &doc[start..end];
    // The block's keys per section, given or commented out.
    let mut documented: Vec<(String, String)> = Vec::new();
    let mut section = String::new();
    for line in block.lines() {
        let l = line.trim_start_matches("# ").trim();
        if let Some(s) = l.strip_prefix('[') {
            if !line.starts_with('#') {
                section = s.split(']').next().unwrap().to_string();
            }
            continue;
        }
        if line.starts_with("  ") {
            continue; // a continued comment
        }
        if let Some((key, _)) = l.split_once(" = ")
            && !key.contains(' ')
        {
            documented.push((section.clone(), key.to_string()));
        }
    }
    let sim = "[data]\nsimulator = \"switching-lds\"\n";
    let probes = [
        ("", format!("zz = 1\n{sim}")),
        ("data", format!("{sim}zz = 1\n")),
        ("data.csv", format!("{sim}[data.csv]\nzz = 1\n")),
        ("model", format!("{sim}[model]\nzz = 1\n")),
        ("model.compat", format!("{sim}[model.compat]\nzz = 1\n")),
        ("train", format!("{sim}[train]\nzz = 1\n")),
        ("eval", format!("{sim}[eval]\nzz = 1\n")),
        ("run", format!("{sim}[run]\nzz = 1\n")),
    ];
    let sections: Vec<&str> = probes.iter().map(|(s, _)| *s).collect();
    for (section, probe) in &probes {
        for key in accepted_keys(probe) {
            // A table key is documented by its section header.
            let full = if section.is_empty() {
                key.clone()
            } else {
                format!("{section}.{key}")
            };
            if sections.contains(&full.as_str()) {
                continue;
            }
            assert!(
                documented.contains(&(section.to_string(), key.clone())),
                "docs/configs.md does not document `{key}` of [{section}]"
            );
        }
    }
    for (section, key) in &documented {
        assert!(
            sections.contains(&section.as_str()),
            "docs/configs.md documents a section [{section}] that does not exist"
        );
        if (section.as_str(), key.as_str()) == ("model", "kind") {
            continue; // the tag that picks the model's keys (their lists: tests/kinds.rs)
        }
        let probe = probes.iter().find(|(s, _)| s == section).unwrap();
        assert!(
            accepted_keys(&probe.1).contains(key),
            "docs/configs.md documents `{key}` in [{section}], which has no such key"
        );
    }
}
