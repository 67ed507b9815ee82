//! A forecast that leaves the rollout bounds is a result, not a failure: `mts3 eval` of a
//! checkpoint whose slow transition was made unstable exits 0 with the scores of the steps
//! before the divergence, the bins after it marked ✗, and one warning line naming the remedies.

use mts3::checkpoint::Checkpoint;
use mts3::network::Network;

use crate::program;
use program::{TINY, assert_error, bin, run, stderr, tmp, train_quiet};

#[test]
fn eval_of_a_diverging_checkpoint_writes_its_scores_and_marks_the_bins_after() {
    let dir = tmp("diverged-eval");
    let cfg = dir.join("tiny.toml");
    // Test sequences of 300 steps, so that the open loop has room to diverge.
    let config = TINY
        .replace("epochs = 4", "epochs = 1")
        .replace("trajectories = 12", "trajectories = 10")
        .replace("trajectory_steps = 200", "trajectory_steps = 300")
        .replace("seq_len = 60", "seq_len = 300")
        .replace("window_stride = 30", "window_stride = 300")
        // The paper's model: a stable one would be projected back when it is loaded.
        .replace(
            "decoder_hidden = 8",
            "decoder_hidden = 8\nstable_transitions = false",
        );
    std::fs::write(&cfg, config).unwrap();
    let out = dir.join("run");
    let o = train_quiet(&cfg, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));

    // The slow transition an optimiser step might leave, scaled out of the stable range.
    let path = out.join("checkpoint.safetensors");
    let mut ck = Checkpoint::load(&path).unwrap();
    let Network::Mts3(net) = &mut ck.model else {
        panic!("the tiny config trains MTS3")
    };
    let x = net.slow[0].x;
    for v in net.store.value_mut(x).unwrap().as_mut_slice() {
        *v *= 8.0;
    }
    net.limit_transitions().unwrap();
    ck.save(&path).unwrap();

    let o = run(bin().args(["eval", "--checkpoint"]).arg(&out));
    let (text, err) = (String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(o.status.success(), "exit {:?}: {err}", o.status.code());
    assert!(
        !err.contains("panicked") && !err.contains("error:"),
        "{err}"
    );
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning: ")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(
        warnings[0].contains("left the bounds") && warnings[0].contains("remedies"),
        "{err}"
    );
    assert!(text.contains("| ✗ |"), "{text}");
    assert!(
        text.contains("✗: the open-loop prediction left the bounds at horizon step"),
        "{text}"
    );
    // The bins before the divergence have numbers.
    let first_bin = text
        .lines()
        .find(|l| l.starts_with("| 1–50"))
        .unwrap_or_else(|| panic!("no first bin in {text}"));
    assert!(!first_bin.contains('✗'), "{first_bin}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A training run whose test forecast leaves the bounds (a process noise of 10¹¹ per step: the
/// latent variance passes 10¹² at the first predicted step) finishes with exit 0, its eval files
/// and figures, every bin ✗ and one warning; `mts3 eval` of its checkpoint says the same.
#[test]
fn a_run_that_diverges_in_test_scoring_finishes_with_its_eval_files() {
    let dir = tmp("diverged-run");
    let cfg = dir.join("tiny.toml");
    let config = TINY.replace("epochs = 4", "epochs = 1").replace(
        "decoder_hidden = 8",
        "decoder_hidden = 8\nnoise_init = 1e11",
    );
    std::fs::write(&cfg, config).unwrap();
    let out = dir.join("run");
    let o = train_quiet(&cfg, &out, &[]);
    let err = stderr(&o);
    assert!(o.status.success(), "exit {:?}: {err}", o.status.code());
    let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning: ")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(
        warnings[0].contains("left the bounds at horizon step"),
        "{err}"
    );
    for f in [
        "eval.md",
        "eval.json",
        "checkpoint.safetensors",
        "prediction.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing: {err}");
    }
    let md = std::fs::read_to_string(out.join("eval.md")).unwrap();
    assert!(
        md.contains("| ✗ |") && md.contains("✗: the open-loop prediction"),
        "{md}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    let d = &json["test"]["model"]["diverged"];
    assert!(d["sequences"].as_u64().unwrap() >= 1, "{d}");
    assert!(
        d["first"]["level"].as_str().unwrap().contains("level"),
        "{d}"
    );

    let o = run(bin().args(["eval", "--checkpoint"]).arg(&out));
    let (text, err) = (String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(o.status.success(), "exit {:?}: {err}", o.status.code());
    assert!(
        text.contains("✗: the open-loop prediction left the bounds"),
        "{text}"
    );
    assert_eq!(
        err.lines().filter(|l| l.starts_with("warning: ")).count(),
        1,
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The RKN and HiP-RSSM report their divergence as MTS3 does: a forecast whose latent state
/// leaves the rollout bounds names the first step out of range, in `mts3 predict` (an error:
/// before, the filter op's "forward produced NaN or infinity" once the state overflowed) and in
/// `mts3 eval` (a result, with the warning).
#[test]
fn rkn_and_hip_rssm_name_the_step_their_latent_state_diverged_at() {
    let dir = tmp("diverged-rkn");
    let ctx: String = (0..15).map(|_| "0.1,0.2\n").collect();
    std::fs::write(dir.join("ctx.csv"), ctx).unwrap();
    let actions = |steps: usize| {
        let path = dir.join(format!("act{steps}.csv"));
        std::fs::write(&path, "0.0,0.0\n".repeat(steps)).unwrap();
        path
    };
    for (kind, prefix, extra) in [
        ("rkn", "rkn", ""),
        ("hip-rssm", "hip_rssm", "task_hidden = 8\n"),
    ] {
        let cfg = dir.join(format!("{kind}.toml"));
        let config = format!(
            "name = \"tiny-{kind}\"\n\n[data]\nsimulator = \"switching-lds\"\ntrajectories = 12\n\
             trajectory_steps = 120\nseq_len = 60\nwindow_stride = 30\nvalidation = 0.2\n\
             test = 0.2\n\n[model]\nkind = \"{kind}\"\nwindow = 15\nlatent = 4\nbases = 4\n\
             encoder_hidden = 8\ncontrol_hidden = 8\ndecoder_hidden = 8\n{extra}\
             stable_transitions = false\n\n[train]\nepochs = 1\nbatch_size = 8\nthreads = 2\n\n\
             [eval]\nbin_width = 10\n"
        );
        std::fs::write(&cfg, config).unwrap();
        let out = dir.join(kind);
        let o = train_quiet(&cfg, &out, &[]);
        assert!(o.status.success(), "{kind}: {}", stderr(&o));

        // Every basis transition scaled out of the stable range: the open-loop mean grows about
        // eightfold a step, past 10⁶ within steps and to infinity within 50 in f32.
        let path = out.join("checkpoint.safetensors");
        let mut ck = Checkpoint::load(&path).unwrap();
        let store = ck.model.forecaster_mut().store_mut();
        let basis = store.id(&format!("{prefix}.basis")).unwrap();
        for v in store.value_mut(basis).unwrap().as_mut_slice() {
            *v *= 8.0;
        }
        ck.save(&path).unwrap();

        let predict = |steps: usize| {
            run(bin()
                .args(["predict", "--checkpoint"])
                .arg(&out)
                .arg("--context")
                .arg(dir.join("ctx.csv"))
                .arg("--actions")
                .arg(actions(steps))
                .arg("--out")
                .arg(dir.join("p.npz")))
        };
        let o = predict(600);
        assert_error(
            &o,
            &[
                "open-loop prediction diverged at step",
                "of 600",
                "in the latent state",
            ],
        );
        let err = stderr(&o);
        assert!(!err.contains("custom operation"), "{kind}: {err}");
        // The step named is the first out of range: a plan that ends before it predicts.
        let step: usize = err
            .split("at step ")
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no step in {err}"));
        assert!((15..600).contains(&step), "{kind}: {err}");
        let o = predict(step);
        assert!(o.status.success(), "{kind}, {step} steps: {}", stderr(&o));

        // Scored, the divergence is a result: exit 0 and one warning naming the latent state.
        let o = run(bin().args(["eval", "--checkpoint"]).arg(&out));
        let err = stderr(&o);
        assert!(
            o.status.success(),
            "{kind}: exit {:?}: {err}",
            o.status.code()
        );
        let warnings: Vec<&str> = err.lines().filter(|l| l.starts_with("warning: ")).collect();
        assert_eq!(warnings.len(), 1, "{kind}: {err}");
        assert!(
            warnings[0].contains("left the bounds") && warnings[0].contains("in the latent state"),
            "{kind}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
