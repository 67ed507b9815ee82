//! `first_beyond`, the check every filter step and every prediction runs on its beliefs: its
//! vectorized fast path (all values within a bound in `T`) must never hide a value beyond the
//! bound, a NaN or an infinity, and the row and words it reports are those of a plain scan.

use mts3_train::predict::first_beyond;
use proptest::prelude::*;

/// The plain scan the fast path must agree with.
fn reference(buf: &[f64], width: usize, bound: f64) -> Option<usize> {
    buf.iter()
        .position(|&v| v.is_nan() || v.abs() > bound)
        .map(|i| i / width)
}

fn special(k: u8, bound: f64) -> f64 {
    match k % 8 {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => bound,
        4 => -bound,
        5 => bound * (1.0 + 1e-7),
        6 => -bound * (1.0 + 1e-7),
        _ => bound * (1.0 - 1e-7),
    }
}

proptest! {
    #[test]
    fn fast_path_agrees_with_a_plain_scan(
        values in prop::collection::vec(-2.0f64..2.0, 1..200),
        specials in prop::collection::vec((0usize..200, any::<u8>()), 0..3),
        bound_choice in 0usize..4,
        width in 1usize..7,
    ) {
        let bound = [1e6, 1e12, f64::MAX, 1.5][bound_choice];
        let mut buf = values.iter().map(|v| v * bound.min(1e30)).collect::<Vec<f64>>();
        for &(at, k) in &specials {
            let n = buf.len();
            buf[at % n] = special(k, bound);
        }
        let want = reference(&buf, width, bound);
        prop_assert_eq!(first_beyond(&buf, width, bound, "mean").map(|f| f.0), want);
        // In f32 the values are rounded first; the reference sees the same rounded values.
        let buf32: Vec<f32> = buf.iter().map(|&v| v as f32).collect();
        let wide: Vec<f64> = buf32.iter().map(|&v| f64::from(v)).collect();
        prop_assert_eq!(
            first_beyond(&buf32, width, bound, "mean").map(|f| f.0),
            reference(&wide, width, bound)
        );
    }
}

#[test]
fn words_name_the_value() {
    let buf = [0.0f32, 1.0, f32::NAN, 3.0];
    let (row, words) = first_beyond(&buf, 2, 1e6, "mean").unwrap();
    assert_eq!(row, 1);
    assert!(words.contains("NaN"), "{words}");
    let buf = [0.0f32, 2e6];
    let (row, words) = first_beyond(&buf, 1, 1e6, "variance").unwrap();
    assert_eq!(row, 1);
    assert!(words.starts_with("variance 2.00e6"), "{words}");
    assert!(first_beyond(&[f32::MAX, -f32::MAX], 1, f64::MAX, "mean").is_none());
    assert_eq!(
        first_beyond(&[0.0f32, f32::INFINITY], 1, f64::MAX, "mean")
            .unwrap()
            .0,
        1
    );
}
