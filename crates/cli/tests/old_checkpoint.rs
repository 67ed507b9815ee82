//! A checkpoint and run folder written before `stable_transitions` was the default (mts3 0.1.0
//! at commit 2de4c3d, `fixtures/paper-mts3-0.1.0`: a 2-epoch tiny MTS3, 8 KB) keep meaning what
//! they meant: the paper's model. Its `config.toml` has no `stable_transitions` key, which then
//! meant off; read from a run folder it still does, while the same text as a user's config gets
//! today's default. Scored by this build, the checkpoint gives the numbers it gave then.

use std::path::{Path, PathBuf};

use mts3::RunConfig;
use mts3::checkpoint::Checkpoint;
use mts3::network::Network;

use crate::program;
use program::{bin, run, stderr, tmp};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/paper-mts3-0.1.0")
}

#[test]
fn an_old_run_folder_and_checkpoint_read_as_the_papers_model() {
    let config = fixture().join("config.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    assert!(
        !text.contains("stable_transitions"),
        "the fixture is a file of before"
    );
    let written = RunConfig::load_run_folder(&config).unwrap();
    assert!(!written.model.as_mts3().unwrap().stable_transitions);
    let user = RunConfig::from_toml(&text, &config).unwrap();
    assert!(user.model.as_mts3().unwrap().stable_transitions);
    let preset = RunConfig::from_preset("switching-lds", None).unwrap();
    assert!(preset.model.as_mts3().unwrap().stable_transitions);
    // Written again, the run folder's config records the choice.
    assert!(
        written
            .to_toml()
            .unwrap()
            .contains("stable_transitions = false")
    );

    let ck = Checkpoint::load(&fixture().join("checkpoint.safetensors")).unwrap();
    let Network::Mts3(net) = &ck.model else {
        panic!("the fixture is MTS3")
    };
    assert!(!net.config().stable_transitions);
}

#[test]
fn an_old_checkpoint_scores_as_it_did() {
    // Scored from a copy: `mts3 eval` reads the folder (config and checkpoint) and writes
    // nothing into the source tree.
    let dir = tmp("old-checkpoint");
    let run_dir = dir.join("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    for f in ["checkpoint.safetensors", "config.toml"] {
        std::fs::copy(fixture().join(f), run_dir.join(f)).unwrap();
    }
    let json = dir.join("eval.json");
    let o = run(bin()
        .args(["eval", "--checkpoint"])
        .arg(&run_dir)
        .arg("--json")
        .arg(&json));
    assert!(o.status.success(), "{}", stderr(&o));
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let want: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture().join("expected-eval.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(got["model"]["pooled"], want["model_pooled"]);
    assert_eq!(got["hold_last"]["pooled"], want["hold_last_pooled"]);
    let _ = std::fs::remove_dir_all(&dir);
}
