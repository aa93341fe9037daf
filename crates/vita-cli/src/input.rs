//! Reading the files users give: errors name the file, the line and the field.

use std::path::Path;

use anyhow::{anyhow, Context, Result};
use serde::de::DeserializeOwned;

/// Reads `path` as JSON into `T`. A malformed file fails with one line:
/// `FILE:LINE:COLUMN: field `PATH`: what is wrong`.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de).map_err(|err| {
        let field = err.path().to_string();
        let inner = err.inner();
        let (line, column) = (inner.line(), inner.column());
        // serde_json appends " at line L column C"; the position leads our message instead.
        let mut what = inner.to_string();
        if let Some(at) = what.rfind(" at line ") {
            what.truncate(at);
        }
        if starts_with_non_json_number(&text, line, column) {
            what.push_str(" (NaN and Infinity are not JSON; values must be finite numbers)");
        }
        let field = if field == "." {
            String::new()
        } else {
            format!(" field `{field}`:")
        };
        anyhow!("{}:{line}:{column}:{field} {what}", path.display())
    })
}

/// Whether the text at 1-based (`line`, `column`) reads NaN or [-]Infinity, which Python's
/// `json.dump` writes by default but JSON does not allow.
fn starts_with_non_json_number(text: &str, line: usize, column: usize) -> bool {
    let Some(row) = text.lines().nth(line.saturating_sub(1)) else {
        return false;
    };
    let start = column.saturating_sub(1).min(row.len());
    // serde_json points at the offending character or just past it; look around both.
    let from = row[..start].rfind([',', '[', ':']).map_or(0, |i| i + 1);
    let rest = row[from..].trim_start();
    ["NaN", "Infinity", "-Infinity"]
        .iter()
        .any(|w| rest.starts_with(w))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spots_python_nan() {
        let text = "{\"values\": [0.1,\n NaN, 2]}";
        assert!(starts_with_non_json_number(text, 2, 2));
        assert!(!starts_with_non_json_number(text, 1, 14));
    }
}
