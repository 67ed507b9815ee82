//! The safetensors container (`TensorFile`, `TensorFileWriter`): a round trip gives the values
//! bit for bit in both dtypes, the bytes depend on the content only, and every way a file or a
//! read can be wrong is a typed error naming the tensor.

use mts3_nn::{TensorFile, TensorFileError, TensorFileWriter};
use proptest::prelude::*;

/// Up to four tensors of shapes up to 4 × 5 with finite values, and up to three metadata entries.
fn tensors() -> impl Strategy<Value = Vec<([usize; 2], Vec<f64>)>> {
    prop::collection::vec(
        (1usize..=4, 1usize..=5)
            .prop_flat_map(|(r, c)| (Just([r, c]), prop::collection::vec(-1e6f64..1e6, r * c))),
        0..=4,
    )
}

fn metadata() -> impl Strategy<Value = Vec<(String, String)>> {
    prop::collection::btree_map("[a-z_]{1,8}", "[ -~]{0,12}", 0..=3)
        .prop_map(|m| m.into_iter().collect())
}

fn write(
    tensors: &[([usize; 2], Vec<f64>)],
    meta: &[(String, String)],
    f32s: bool,
    reverse: bool,
) -> Vec<u8> {
    let mut w = TensorFileWriter::new();
    let mut order: Vec<usize> = (0..tensors.len()).collect();
    if reverse {
        order.reverse();
    }
    for i in order {
        let (shape, v) = &tensors[i];
        if f32s {
            let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
            w.push(format!("t{i}"), *shape, &v).unwrap();
        } else {
            w.push(format!("t{i}"), *shape, v).unwrap();
        }
    }
    let mut meta = meta.to_vec();
    if reverse {
        meta.reverse();
    }
    for (k, v) in meta {
        w.push_metadata(k, v);
    }
    w.to_bytes().unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn round_trip_is_bit_exact_and_bytes_depend_on_content_only(
        t in tensors(),
        meta in metadata(),
        f32s in any::<bool>(),
    ) {
        let bytes = write(&t, &meta, f32s, false);
        // Another insertion order of tensors and metadata: the same file.
        prop_assert_eq!(&bytes, &write(&t, &meta, f32s, true));
        let file = TensorFile::parse(&bytes).unwrap();
        prop_assert_eq!(file.len(), t.len());
        for (k, v) in &meta {
            prop_assert_eq!(file.metadata_value(k), Some(v.as_str()));
        }
        prop_assert_eq!(file.metadata().is_some(), !meta.is_empty());
        for (i, (shape, v)) in t.iter().enumerate() {
            let name = format!("t{i}");
            if f32s {
                let mut out = vec![0.0f32; v.len()];
                file.read_into(&name, *shape, &mut out).unwrap();
                let want: Vec<u32> = v.iter().map(|&x| (x as f32).to_bits()).collect();
                prop_assert_eq!(out.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), want);
                // F32 read as f64 is converted exactly; as an exact f64 read it is refused.
                let mut wide = vec![0.0f64; v.len()];
                file.read_converted_into(&name, *shape, &mut wide).unwrap();
                prop_assert!(wide.iter().zip(&out).all(|(a, b)| *a == f64::from(*b)));
                let refused = matches!(
                    file.read_into(&name, *shape, &mut wide),
                    Err(TensorFileError::Dtype { .. })
                );
                prop_assert!(refused);
            } else {
                let mut out = vec![0.0f64; v.len()];
                file.read_into(&name, *shape, &mut out).unwrap();
                prop_assert_eq!(
                    out.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
                );
                let (any, found) = file.read_f64(&name).unwrap();
                prop_assert_eq!(any, out);
                prop_assert_eq!(found, shape.to_vec());
            }
        }
        let names: Vec<String> = (0..t.len()).map(|i| format!("t{i}")).collect();
        prop_assert!(file.names_not_in(&names).is_empty());
    }

    #[test]
    fn every_truncation_is_unreadable(t in tensors(), meta in metadata(), cut in 0.0f64..1.0) {
        let bytes = write(&t, &meta, true, false);
        let len = ((bytes.len() as f64) * cut) as usize;
        let unreadable = matches!(
            TensorFile::parse(&bytes[..len]),
            Err(TensorFileError::Unreadable(_))
        );
        prop_assert!(unreadable);
    }
}

#[test]
fn the_checksum_sees_a_flipped_data_byte_and_agrees_with_the_writer() {
    let mut w = TensorFileWriter::new();
    w.push("b", [1, 2], &[1.0f32, 2.0]).unwrap();
    w.push("a", [2, 1], &[3.0f32, 4.0]).unwrap();
    let bytes = w.to_bytes().unwrap();
    let sum = TensorFile::parse(&bytes).unwrap().checksum();
    assert_eq!(sum, w.checksum());
    assert!(sum.starts_with("fnv1a64:") && sum.len() == 8 + 16, "{sum}");
    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x01;
    assert_ne!(TensorFile::parse(&flipped).unwrap().checksum(), sum);
}

#[test]
fn the_content_checksum_sees_the_metadata_too_and_agrees_with_the_writer() {
    let write = |norm: &str, order_swapped: bool| {
        let mut w = TensorFileWriter::new();
        let mut tensors = [("a", [1, 2], [1.0f32, 2.0]), ("b", [2, 1], [3.0f32, 4.0])];
        if order_swapped {
            tensors.reverse();
        }
        for (name, shape, values) in tensors {
            w.push(name, shape, &values).unwrap();
        }
        w.push_metadata("normalizer", norm);
        w.push_metadata("format", "example");
        let sum = w.content_checksum("checksum");
        w.push_metadata("checksum", sum.clone());
        (w.to_bytes().unwrap(), sum)
    };
    let (bytes, sum) = write("{\"std\": 1.5}", false);
    let file = TensorFile::parse(&bytes).unwrap();
    // The stored sum is left out of what it sums; the reader agrees with the writer.
    assert_eq!(file.content_checksum("checksum"), sum);
    assert!(sum.starts_with("fnv1a64:") && sum.len() == 8 + 16, "{sum}");
    // Independent of the order of writing; a digit of the metadata changes it; so does a
    // tensor byte, and the tensor-only checksum does not see the metadata.
    assert_eq!(write("{\"std\": 1.5}", true).1, sum);
    let (other, other_sum) = write("{\"std\": 1.6}", false);
    assert_ne!(other_sum, sum);
    assert_eq!(
        TensorFile::parse(&other).unwrap().checksum(),
        file.checksum()
    );
    let mut flipped = bytes.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x01;
    assert_ne!(
        TensorFile::parse(&flipped)
            .unwrap()
            .content_checksum("checksum"),
        sum
    );
    assert_eq!(file.largest_extent(), 2);
    assert_eq!(file.shape("b"), Some(vec![2, 1]));
    assert_eq!(file.shape("c"), None);
}

#[test]
fn each_bad_read_is_a_typed_error_that_says_what() {
    let mut w = TensorFileWriter::new();
    w.push("w", [2, 3], &[0.0f32; 6]).unwrap();
    w.push("bias", [1, 3], &[1.0f32, 2.0, 3.0]).unwrap();
    w.push("d", [1, 2], &[1.0f64, 2.0]).unwrap();
    let bytes = w.to_bytes().unwrap();
    let file = TensorFile::parse(&bytes).unwrap();
    let mut out = [0.0f32; 6];

    let e = file.read_into("nope", [2, 3], &mut out).unwrap_err();
    assert_eq!(e.to_string(), "tensor `nope` (F32 [2, 3]) missing");
    let e = file.read_into("w", [3, 2], &mut out).unwrap_err();
    assert_eq!(e.to_string(), "tensor `w`: shape [2, 3], expected [3, 2]");
    let e = file.read_into("w", [2, 3], &mut out[..5]).unwrap_err();
    assert!(matches!(e, TensorFileError::Length { len: 5, .. }), "{e}");
    let e = file.read_into("d", [1, 2], &mut out[..2]).unwrap_err();
    assert_eq!(e.to_string(), "tensor `d`: dtype F64, expected F32");
    assert_eq!(file.names_not_in(&["w", "bias"]), ["d"]);
    assert!(file.contains("bias") && !file.contains("nope"));
    assert!(file.read_f64("nope").is_err());

    // A 1-D tensor of n values is read as 1 × n.
    let raw = safetensors::serialize(
        [(
            "x",
            safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                vec![3],
                &[0u8, 0, 128, 63, 0, 0, 0, 64, 0, 0, 64, 64],
            )
            .unwrap(),
        )],
        None,
    )
    .unwrap();
    let mut x = [0.0f32; 3];
    TensorFile::parse(&raw)
        .unwrap()
        .read_into("x", [1, 3], &mut x)
        .unwrap();
    assert_eq!(x, [1.0, 2.0, 3.0]);

    // A NaN stored by another tool is refused on reading, with its position.
    let nan = safetensors::serialize(
        [(
            "n",
            safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                vec![1, 2],
                &[0u8, 0, 128, 63, 0, 0, 192, 127],
            )
            .unwrap(),
        )],
        None,
    )
    .unwrap();
    let e = TensorFile::parse(&nan)
        .unwrap()
        .read_converted_into("n", [1, 2], &mut [0.0f64; 2])
        .unwrap_err();
    assert_eq!(
        e.to_string(),
        "tensor `n`: value 1 is NaN, expected finite values"
    );
}

#[test]
fn each_bad_write_is_refused() {
    let mut w = TensorFileWriter::new();
    let e = w.push("a", [2, 2], &[1.0f32; 3]).unwrap_err();
    assert_eq!(e.to_string(), "tensor `a`: 3 values for shape [2, 2]");
    let e = w.push("a", [1, 2], &[1.0f32, f32::INFINITY]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "refusing to write tensor `a`: value 1 is inf"
    );
    let e = w.push("a", [usize::MAX, 2], &[1.0f32]).unwrap_err();
    assert!(matches!(e, TensorFileError::Length { .. }), "{e}");
    w.push("a", [1, 1], &[1.0f32]).unwrap();
    let e = w.push("a", [1, 1], &[2.0f32]).unwrap_err();
    assert!(matches!(e, TensorFileError::Duplicate { .. }), "{e}");
    assert_eq!(w.len(), 1);
}

#[test]
fn garbage_is_unreadable() {
    for bytes in [&b""[..], b"not a safetensors file", &[255u8; 64]] {
        assert!(matches!(
            TensorFile::parse(bytes),
            Err(TensorFileError::Unreadable(_))
        ));
    }
}
