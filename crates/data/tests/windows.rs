//! Windowing and batching against dense index-formula references, over random shapes.

use mts3_data::{Batch, Channel, Metadata, Trajectory, TrajectorySet};
use proptest::prelude::*;

/// Value of state channel `c` at row `r` of trajectory `j` (unique per position).
fn state(j: usize, r: usize, c: usize) -> f32 {
    (j * 10_000 + r * 10 + c) as f32
}

fn action(j: usize, r: usize, c: usize) -> f32 {
    -((j * 10_000 + r * 10 + c) as f32) - 0.5
}

fn set(lens: &[usize], ds: usize, da: usize) -> TrajectorySet {
    let trs = lens
        .iter()
        .enumerate()
        .map(|(j, &l)| {
            let s = (0..l)
                .flat_map(|r| (0..ds).map(move |c| state(j, r, c)))
                .collect();
            let a = (0..l - 1)
                .flat_map(|r| (0..da).map(move |c| action(j, r, c)))
                .collect();
            Trajectory::new(format!("t{j}"), s, ds, a, da).unwrap()
        })
        .collect();
    let meta = Metadata::new(
        Channel::numbered("s", ds, ""),
        Channel::numbered("a", da, ""),
        10.0,
        "prop",
    );
    TrajectorySet::new(trs, meta).unwrap()
}

proptest! {
    #[test]
    fn windows_match_the_index_formula(
        lens in proptest::collection::vec(2usize..40, 1..6),
        t in 1usize..12,
        stride in 1usize..7,
        ds in 1usize..4,
        da in 0usize..3,
    ) {
        let set = set(&lens, ds, da);
        // Reference: enumerate starts directly.
        let mut starts = Vec::new();
        for (j, &l) in lens.iter().enumerate() {
            let mut s = 0;
            while s + t < l {
                starts.push((j, s));
                s += stride;
            }
        }
        let got = set.windows(t, stride);
        if starts.is_empty() {
            prop_assert!(got.is_err());
            return Ok(());
        }
        let d = got.unwrap();
        prop_assert_eq!(d.n_sequences(), starts.len());
        let origins = set.window_origins(t, stride);
        for (i, &(j, s)) in starts.iter().enumerate() {
            prop_assert_eq!((origins[i].trajectory, origins[i].start), (j, s));
            for k in 0..t {
                for c in 0..ds {
                    prop_assert_eq!(d.sequence_obs(i)[k * ds + c], state(j, s + k, c));
                    prop_assert_eq!(d.sequence_targets(i)[k * ds + c], state(j, s + k + 1, c));
                }
                for c in 0..da {
                    prop_assert_eq!(d.sequence_act(i)[k * da + c], action(j, s + k, c));
                }
            }
        }
        // A batch of all windows in reverse order is the time-major transpose.
        let idx: Vec<usize> = (0..d.n_sequences()).rev().collect();
        let b = Batch::gather(&d, &idx).unwrap();
        for k in 0..t {
            for (pos, &i) in idx.iter().enumerate() {
                prop_assert_eq!(&b.obs_step(k)[pos * ds..(pos + 1) * ds], &d.sequence_obs(i)[k * ds..(k + 1) * ds]);
                prop_assert_eq!(&b.act_step(k)[pos * da..(pos + 1) * da], &d.sequence_act(i)[k * da..(k + 1) * da]);
            }
        }
    }
}
