//! Parity with open_clip's own Python pipeline. Expected values come from
//! `scripts/make_encoder_fixtures.py` (open_clip 4.3.0, PIL, torch 2.13.0), committed under
//! tests/fixtures/; the encoders are exported with the same seeds by
//! `scripts/export_openclip.py`.

use vita_tests as common;

use std::collections::HashMap;

use serde_json::Value;
use tch::{Device, Kind, Tensor};
use vita_encoder::{load_image, resize_crop, ClipTokenizer, Encoder, Precision};

fn safetensors(name: &str) -> HashMap<String, Tensor> {
    Tensor::read_safetensors(common::fixture(name))
        .unwrap()
        .into_iter()
        .collect()
}

fn image_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(common::fixture("images"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    names
}

#[test]
fn token_ids_match_open_clip() {
    let dir = common::encoder_dir("tiny");
    let tokenizer = ClipTokenizer::from_file(&dir.join("tokenizer.json"), 77).unwrap();
    let fx: Value =
        serde_json::from_str(&std::fs::read_to_string(common::fixture("texts.json")).unwrap())
            .unwrap();
    let cases = fx["cases"].as_array().unwrap();
    assert!(cases.len() >= 200, "corpus has {} strings", cases.len());
    let (mut checked, mut ftfy_only) = (0, 0);
    for case in cases {
        let text = case["text"].as_str().unwrap();
        let want: Vec<i64> = case["ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        let got = tokenizer.encode(text).unwrap();
        if case["ftfy_only"].as_bool().unwrap() {
            // The documented exception: ftfy's repair of mojibake is not reproduced.
            ftfy_only += 1;
            continue;
        }
        assert_eq!(got, want, "token ids differ for {text:?}");
        checked += 1;
    }
    assert!(
        checked >= 200 && ftfy_only <= 5,
        "checked {checked}, ftfy-only {ftfy_only}"
    );
}

#[test]
fn preprocessing_matches_open_clip_within_two_levels() {
    let want = safetensors("pixels.safetensors");
    for name in image_names() {
        let image = load_image(&common::fixture("images").join(&name)).unwrap();
        let ours = resize_crop(&image, 224);
        let ours = Tensor::from_slice(ours.as_raw())
            .view([224, 224, 3])
            .permute([2, 0, 1])
            .to_kind(Kind::Int);
        let theirs = want[&name].to_kind(Kind::Int);
        let max_diff = (ours - theirs).abs().max().int64_value(&[]);
        assert!(max_diff <= 2, "{name}: max pixel difference {max_diff}/255");
    }
}

fn cosines(a: &Tensor, b: &Tensor) -> Vec<f64> {
    let c = (a * b).sum_dim_intlist([-1].as_slice(), false, Kind::Float)
        / (a.norm_scalaropt_dim(2, [-1].as_slice(), false)
            * b.norm_scalaropt_dim(2, [-1].as_slice(), false));
    Vec::<f64>::try_from(c.to_kind(Kind::Double)).unwrap()
}

fn check_embeddings(encoder_name: &str) {
    check_embeddings_of(encoder_name, encoder_name, Precision::Fp32, 0.9999);
}

/// The image embeddings of `precision`'s tower of the export `encoder_name` against open_clip's
/// fp32 ones of `model` (the fixture's name), each at cosine `bar` or above; the text tower
/// (always fp32) at 0.9999.
fn check_embeddings_of(encoder_name: &str, model: &str, precision: Precision, bar: f64) {
    let dir = common::encoder_dir(encoder_name);
    let encoder = Encoder::load_precision(&dir, Device::Cpu, precision).unwrap();
    assert_eq!(encoder.precision(), precision);
    let want = safetensors(&format!("embeddings-{model}.safetensors"));
    let images: Vec<_> = image_names()
        .iter()
        .map(|n| load_image(&common::fixture("images").join(n)).unwrap())
        .collect();
    let ours = encoder.encode_images(&images).unwrap();
    assert_eq!(
        ours.size(),
        [images.len() as i64, encoder.embed_dim() as i64]
    );
    for (name, cos) in image_names().iter().zip(cosines(&ours, &want["image"])) {
        assert!(
            cos >= bar,
            "{encoder_name} ({precision}) image {name}: cosine {cos}"
        );
    }
    // The texts of scripts/make_encoder_fixtures.py's EMBED_TEXTS, in order.
    let texts = [
        "put the red block in the bowl",
        "open the drawer",
        "Sweep the beans into the dustpan.",
        "fold the cloth in half",
        "stack the green cup on the blue cup",
        "",
    ];
    let ours = encoder.encode_texts(&texts).unwrap();
    for (text, cos) in texts.iter().zip(cosines(&ours, &want["text"])) {
        assert!(cos >= 0.9999, "{encoder_name} text {text:?}: cosine {cos}");
    }
    // L2-normalized.
    let norms = Vec::<f64>::try_from(
        ours.norm_scalaropt_dim(2, [-1].as_slice(), false)
            .to_kind(Kind::Double),
    )
    .unwrap();
    assert!(norms.iter().all(|n| (n - 1.0).abs() < 1e-5), "{norms:?}");
}

#[test]
fn tiny_embeddings_match_open_clip() {
    check_embeddings("tiny");
}

#[test]
fn vit_b_32_random_init_embeddings_match_open_clip() {
    check_embeddings("vit-b-32-random");
}

#[test]
fn bf16_and_int8_towers_stay_within_their_bars_of_open_clip_fp32() {
    // The parity bars: bf16 cosine >= 0.9999, int8 >= 0.995, on the parity images.
    for (export, model) in [
        ("tiny-precisions", "tiny"),
        ("vit-b-32-random-precisions", "vit-b-32-random"),
    ] {
        check_embeddings_of(export, model, Precision::Bf16, 0.9999);
        check_embeddings_of(export, model, Precision::Int8, 0.995);
    }
    // A precision the folder lacks is named, with the export that makes it.
    let err = Encoder::load_precision(&common::encoder_dir("tiny"), Device::Cpu, Precision::Int8)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no int8 image tower") && err.contains("--precision int8"),
        "{err}"
    );
}
