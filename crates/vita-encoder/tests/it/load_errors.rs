//! Bad input gets errors that name the file and say what to do.

use vita_tests as common;

use std::path::Path;

use tch::Device;
use vita_encoder::{load_image, Encoder, Error};

#[test]
fn unreadable_images_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(common::fixture("images/bridge_640x480.jpg")).unwrap();
    let cases: [(&str, Vec<u8>, &str); 4] = [
        ("empty.jpg", vec![], "empty"),
        (
            "truncated.jpg",
            good[..good.len() / 2].to_vec(),
            "truncated",
        ),
        (
            "garbage.png",
            b"not an image at all".to_vec(),
            "cannot decode",
        ),
        (
            "corrupt.jpg",
            [&good[..200], &[0u8; 300][..], &[0xFF, 0xD9][..]].concat(),
            "corrupt",
        ),
    ];
    for (name, bytes, what) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let err = load_image(&path).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains(name) && msg.contains(what), "{name}: {msg}");
    }
    let err = load_image(Path::new("/no/such/frame.jpg")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
}

#[test]
fn missing_or_foreign_encoder_says_what_to_run() {
    let dir = tempfile::tempdir().unwrap();
    let err = Encoder::load(&dir.path().join("nope"), Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("export_openclip.py"), "{err}");

    // An encoder folder from another schema version.
    let src = common::encoder_dir("tiny");
    let copy = dir.path().join("old");
    std::fs::create_dir(&copy).unwrap();
    for f in ["image.pt", "text.pt", "tokenizer.json", "encoder.json"] {
        std::fs::copy(src.join(f), copy.join(f)).unwrap();
    }
    let json = std::fs::read_to_string(copy.join("encoder.json")).unwrap();
    std::fs::write(
        copy.join("encoder.json"),
        json.replace("\"schema_version\": 1", "\"schema_version\": 99"),
    )
    .unwrap();
    let err = Encoder::load(&copy, Device::Cpu).unwrap_err().to_string();
    assert!(
        err.contains("schema_version 99") && err.contains("re-export"),
        "{err}"
    );

    // A TorchScript file that does not load.
    std::fs::write(copy.join("encoder.json"), &json).unwrap();
    std::fs::write(copy.join("image.pt"), b"junk").unwrap();
    let err = Encoder::load(&copy, Device::Cpu).unwrap_err().to_string();
    assert!(
        err.contains("image.pt") && err.contains("TorchScript"),
        "{err}"
    );

    // Traced on the CPU, asked for CUDA.
    std::fs::copy(src.join("image.pt"), copy.join("image.pt")).unwrap();
    let err = Encoder::load(&copy, Device::Cuda(0))
        .unwrap_err()
        .to_string();
    assert!(err.contains("--device cuda"), "{err}");
}
