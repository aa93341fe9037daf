//! A safetensors file's layout checked from its header, before libtorch reads it: a file cut
//! short (a copy that stopped, a full disk) is named as such instead of libtorch's
//! `MetadataIncompleteBuffer`.

use std::io::Read;
use std::path::Path;

/// The largest header accepted (safetensors itself allows 100 MB).
const MAX_HEADER: u64 = 100 << 20;

/// Why `path` is not a whole safetensors file, from its header alone: `None` when the header
/// parses and the tensors' data it describes ends exactly where the file does.
pub fn safetensors_problem(path: &Path) -> Option<String> {
    let mut file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) => return Some(format!("cannot be read ({e})")),
    };
    let size = file.metadata().map(|m| m.len()).unwrap_or(0);
    let damaged = "copy it again, or write it again (train again for a checkpoint)";
    let mut len = [0u8; 8];
    if size < 8 || file.read_exact(&mut len).is_err() {
        return Some(format!(
            "is {size} bytes, too short for a safetensors file: it is empty or truncated; {damaged}"
        ));
    }
    let header_len = u64::from_le_bytes(len);
    if header_len > MAX_HEADER {
        return Some(format!(
            "is not a safetensors file (its first 8 bytes claim a header of {header_len} bytes)"
        ));
    }
    if 8 + header_len > size {
        return Some(format!(
            "is truncated: its header needs {} bytes, the file holds {size}; {damaged}",
            8 + header_len
        ));
    }
    let mut header = vec![0u8; header_len as usize];
    if let Err(e) = file.read_exact(&mut header) {
        return Some(format!("cannot be read ({e})"));
    }
    let Ok(serde_json::Value::Object(entries)) = serde_json::from_slice(&header) else {
        return Some(format!(
            "is not a safetensors file (its header is not a JSON object); {damaged}"
        ));
    };
    let mut end = 0u64;
    for (name, entry) in &entries {
        if name == "__metadata__" {
            continue;
        }
        let offsets = entry["data_offsets"].as_array().and_then(|o| {
            let (a, b) = (o.first()?.as_u64()?, o.get(1)?.as_u64()?);
            (o.len() == 2 && a <= b).then_some((a, b))
        });
        let Some((_, b)) = offsets else {
            return Some(format!(
                "is damaged: tensor '{name}' has no valid data_offsets in the header; {damaged}"
            ));
        };
        end = end.max(b);
    }
    let want = 8 + header_len + end;
    match want.cmp(&size) {
        std::cmp::Ordering::Equal => None,
        std::cmp::Ordering::Greater => Some(format!(
            "is truncated: its header describes {want} bytes, the file holds {size}; {damaged}"
        )),
        std::cmp::Ordering::Less => Some(format!(
            "is damaged: its header describes {want} bytes, the file holds {size} (data after \
             the last tensor); {damaged}"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(dir: &Path, header: &str, data: usize) -> std::path::PathBuf {
        let path = dir.join("t.safetensors");
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header.as_bytes());
        bytes.extend(vec![0u8; data]);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn whole_truncated_and_foreign_files_are_told_apart() {
        let dir = tempfile::tempdir().unwrap();
        let header = r#"{"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"__metadata__":{}}"#;
        assert_eq!(safetensors_problem(&file(dir.path(), header, 8)), None);
        let why = safetensors_problem(&file(dir.path(), header, 5)).unwrap();
        assert!(why.contains("truncated") && why.contains("holds"), "{why}");
        let why = safetensors_problem(&file(dir.path(), header, 9)).unwrap();
        assert!(why.contains("after the last tensor"), "{why}");
        let path = dir.path().join("short");
        std::fs::write(&path, b"abc").unwrap();
        assert!(safetensors_problem(&path).unwrap().contains("too short"));
        std::fs::write(&path, b"{\"not\": \"safetensors\"}").unwrap();
        assert!(safetensors_problem(&path)
            .unwrap()
            .contains("not a safetensors file"));
    }
}
