//! Byte fuzzing of the readers that take users' files (issue 35): the npz / npy reader and the
//! JSONL manifest parser get mutated, truncated and made-up inputs, and each must answer with
//! a value or an error — never a panic, and never an allocation of what a header merely claims
//! (that would abort the test process). Bounded: a fixed number of proptest cases per target
//! (seconds in the test command), no failure files written.

use std::path::Path;

use proptest::prelude::*;
use vita_store::npz::{Dtype, Npy, NpzReader, NpzWriter};
use vita_store::{list_trajectories, SourceSpec};

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A small valid archive: rewards, terminals, tasks and a frames array.
fn valid_npz(dir: &Path) -> Vec<u8> {
    let path = dir.join("valid.npz");
    let mut w = NpzWriter::new();
    w.add("rewards", Npy::from_f32(vec![3], &[0.0, 1.0, 2.0]));
    w.add("terminals", Npy::bools(&[false, false, true]));
    w.add("tasks", Npy::strings(&["open the drawer"; 3]));
    w.add(
        "frames",
        Npy {
            dtype: Dtype::Uint(1),
            shape: vec![3, 2, 2, 3],
            data: (0..36).collect(),
        },
    );
    w.write(&path, None).unwrap();
    std::fs::read(&path).unwrap()
}

/// Opens `bytes` as an archive and reads every array every way a command does.
fn read_all(dir: &Path, bytes: &[u8]) {
    let path = dir.join("fuzz.npz");
    std::fs::write(&path, bytes).unwrap();
    let Ok(mut npz) = NpzReader::open(&path) else {
        return;
    };
    for name in npz.names() {
        let _ = npz.info(&name);
        if let Ok(array) = npz.read(&name) {
            let _ = array.to_f64();
            let _ = array.to_strings();
        }
        if let Ok(mut rows) = npz.rows(&name) {
            let _ = rows.next_rows(1);
            let _ = rows.skip_rows(1);
        }
    }
}

proptest! {
    #![proptest_config(config(500))]

    /// A valid archive with bytes overwritten anywhere and maybe cut short.
    #[test]
    fn mutated_archives_are_refused_or_read(
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..12),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = valid_npz(dir.path());
        for (at, b) in edits {
            let i = at.index(bytes.len());
            bytes[i] = b;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len() + 1));
        }
        read_all(dir.path(), &bytes);
    }

    /// Arrays whose header claims any shape and type over a few bytes of data (the 60 GB
    /// header of a few KB): refused from the header, before allocating.
    #[test]
    fn headers_claiming_any_shape_are_refused_before_allocating(
        shape in prop::collection::vec(any::<usize>(), 0..5),
        kind in 0usize..6,
        data in prop::collection::vec(any::<u8>(), 0..64),
    ) {
        let dtype = [Dtype::Bool, Dtype::Uint(1), Dtype::Int(8), Dtype::F32, Dtype::F64, Dtype::Str(1 << 30)][kind];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("claims.npz");
        let mut w = NpzWriter::new();
        w.add("x", Npy { dtype, shape, data });
        w.write(&path, None).unwrap();
        read_all(dir.path(), &std::fs::read(&path).unwrap());
    }

    /// Manifest lines made of JSON fragments, stray bytes and blank lines.
    #[test]
    fn manifests_of_any_lines_are_listed_or_refused(
        lines in prop::collection::vec(
            prop_oneof![
                Just(r#"{"id": "a", "task": "open the drawer", "frames": ["f.png"]}"#.to_string()),
                Just(r#"{"id": "b", "task": "t", "video": "v.mp4", "expert": false}"#.to_string()),
                Just(r#"{"id": "c", "task": "", "frames": []}"#.to_string()),
                Just(r#"[1, 2, 3]"#.to_string()),
                Just(String::new()),
                "[ -~]{0,40}",
                prop::collection::vec(any::<u8>(), 0..40)
                    .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
            ],
            0..8,
        ),
        raw_tail in prop::collection::vec(any::<u8>(), 0..16),
    ) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("f.png"), b"not a png").unwrap();
        let path = dir.path().join("manifest.jsonl");
        let mut bytes = lines.join("\n").into_bytes();
        bytes.extend(raw_tail);
        std::fs::write(&path, bytes).unwrap();
        let spec = SourceSpec {
            kind: vita_store::SourceKind::Manifest,
            path: path.clone(),
            camera: String::new(),
            stride: 1,
            max_frames: None,
            dataset: None,
            expert: None,
            split: None,
        };
        let _ = list_trajectories(&spec);
    }
}
