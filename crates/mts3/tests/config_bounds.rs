//! Bounds before allocation: every size of a run configuration is checked — zero,
//! absurd, or more bytes than the machine has — before anything is read, built or written, and
//! the refusal names the key as the user wrote it. Each test was seen failing on the code before
//! (a panic, an abort, or a config that passed validation).

use std::path::Path;

use mts3::config::RunConfig;

fn parse(text: &str) -> mts3::Result<RunConfig> {
    RunConfig::from_toml(text, Path::new("run.toml"))
}

fn err(text: &str) -> String {
    match parse(text) {
        Ok(_) => panic!("config should be refused:\n{text}"),
        Err(e) => e.to_string(),
    }
}

const SIM: &str = "[data]\nsimulator = \"switching-lds\"\nseq_len = 300\n";

#[test]
fn zero_sizes_are_refused_by_key_not_by_a_panic() {
    // Was a division by zero in validation (`seq_len % 0`).
    let e = err(&format!("{SIM}[model]\nstrides = [0]\n"));
    assert!(e.contains("[model] strides = [0]"), "{e}");
    assert!(e.starts_with("config run.toml: "), "{e}");
    let e = err(&format!("{SIM}[model]\nlatent = 0\n"));
    assert!(e.contains("[model] latent = 0: must be positive"), "{e}");
    // Passed validation, trained to the end and failed at scoring.
    let e = err(&format!("{SIM}[train]\ncontext_windows = 0\n"));
    assert!(e.contains("[train] context_windows = 0"), "{e}");
    // A context that covers the windows leaves nothing to score: refused before training.
    let e = err(&format!(
        "{SIM}[model]\nstrides = [75]\n[train]\ncontext_windows = 4\n"
    ));
    assert!(
        e.contains("[train] context_windows = 4") && e.contains("seq_len = 300"),
        "{e}"
    );
    parse(&format!(
        "{SIM}[model]\nstrides = [75]\n[train]\ncontext_windows = 3\n"
    ))
    .unwrap();
    let e = err(&format!("{SIM}[train]\nthreads = 0\n"));
    assert!(e.contains("[train] threads = 0"), "{e}");
    let e = err("[data]\nsimulator = \"switching-lds\"\ntrajectories = 0\n");
    assert!(e.contains("trajectories"), "{e}");
}

#[test]
fn absurd_model_sizes_are_refused_with_the_bytes_they_would_need() {
    for (key, value) in [
        ("latent", "100000"),
        // u64::MAX does not fit TOML's integers; i64::MAX overflows every count all the same.
        ("latent", "9223372036854775807"),
        ("encoder_hidden", "100000000"),
        ("decoder_hidden", "100000000"),
        ("abstract_hidden", "100000000"),
    ] {
        let e = err(&format!("{SIM}[model]\n{key} = {value}\n"));
        assert!(e.contains(&format!("[model] {key} = {value}")), "{e}");
        assert!(e.contains("would need"), "{e}");
        assert!(
            e.contains("bytes") && (e.contains("available") || e.contains("hard cap")),
            "{e}"
        );
    }
    // A baseline's basis transitions multiply the same way.
    let e = err(&format!(
        "{SIM}[model]\nkind = \"rkn\"\nlatent = 1000000\nbases = 1000000\n"
    ));
    assert!(e.contains("would need"), "{e}");
    let e = err(&format!(
        "{SIM}[model]\nkind = \"ar-transformer\"\nembed = 1000000\nheads = 1\n"
    ));
    assert!(e.contains("[model] ") && e.contains("would need"), "{e}");
}

#[test]
fn simulator_draws_beyond_memory_are_refused_before_drawing() {
    // Was a 160 GB allocation and an abort.
    let e = err("[data]\nsimulator = \"switching-lds\"\ntrajectories = 100000000\n");
    assert!(e.contains("[data] trajectories = 100000000"), "{e}");
    assert!(e.contains("simulated data") && e.contains("bytes"), "{e}");
    let e = err("[data]\nsimulator = \"switching-lds\"\ntrajectory_steps = 9223372036854775807\n");
    assert!(e.contains("[data] trajectory_steps"), "{e}");
}

#[test]
fn the_memory_bound_compares_with_what_the_machine_has() {
    let cfg = parse(SIM).unwrap();
    // The paper's model and data fit 1 GB; in 4 MB the data (1.4 MB) fits, training does not.
    cfg.check_sizes(Path::new("run.toml"), Some(1 << 30))
        .unwrap();
    let e = cfg
        .check_sizes(Path::new("run.toml"), Some(4 << 20))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("4194304 bytes) this process has available"),
        "{e}"
    );
    assert!(e.contains("[model] ") && e.contains("training ("), "{e}");
    let e = cfg
        .check_sizes(Path::new("run.toml"), Some(1 << 20))
        .unwrap_err()
        .to_string();
    assert!(e.contains("[data] ") && e.contains("simulated data"), "{e}");
    // Without a machine figure (not Linux) the hard cap still holds.
    let big = parse(&format!("{SIM}[model]\nlatent = 1000000\n"));
    assert!(big.is_err());
}

#[test]
fn time_budgets_that_are_not_a_duration_are_errors() {
    // Were "no limit".
    for v in ["-1.0", "nan", "inf", "-inf"] {
        let e = err(&format!("{SIM}[train]\ntime_budget_s = {v}\n"));
        assert!(e.contains(&format!("[train] time_budget_s = {v}")), "{e}");
        assert!(e.contains("0 = no limit"), "{e}");
    }
    // 0 is no limit, as documented; a positive budget is a budget.
    for v in ["0.0", "600.0"] {
        parse(&format!("{SIM}[train]\ntime_budget_s = {v}\n")).unwrap();
    }
}

#[test]
fn training_rates_are_checked_before_anything_runs() {
    for (key, value) in [
        ("lr", "-0.003"),
        ("clip_norm", "0.0"),
        ("step_observed", "1.5"),
        ("curriculum_max", "nan"),
        ("threads", "100000"),
    ] {
        let e = err(&format!("{SIM}[train]\n{key} = {value}\n"));
        assert!(e.contains(&format!("[train] {key} = {value}")), "{e}");
    }
}
