//! How commands print: the `--format` flag, JSON documents, aligned text tables, and the
//! marker that turns an error into exit code 2.

use std::io::Write;

use anyhow::{Context, Result};
use serde::Serialize;

/// The `--format` of a command's result on stdout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Aligned tables for reading.
    Text,
    /// One JSON document (schema in the README).
    Json,
}

/// Marks an error as a failure of vita itself rather than of its input (exit code 2).
#[derive(Debug)]
pub struct Internal(pub &'static str);

impl std::fmt::Display for Internal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0)
    }
}

impl std::error::Error for Internal {}

/// Whether `err` was marked [`Internal`] anywhere in its chain.
pub fn is_internal(err: &anyhow::Error) -> bool {
    err.chain().any(|e| e.is::<Internal>())
}

/// `err` and its causes on one line, each once (`what: cause: cause`); the library's
/// settings are named as the flags they are (`expert_dataset` as `--expert-dataset`).
pub fn render(err: &anyhow::Error) -> String {
    let parts: Vec<String> = err
        .chain()
        .map(|e| {
            let boxed = || e.downcast_ref::<Box<vita::Error>>().map(|b| &**b);
            (e, e.downcast_ref::<vita::Error>().or_else(boxed))
        })
        .map(|(e, vita)| match vita {
            Some(vita::Error::Setting {
                setting,
                value,
                reason,
            }) => {
                format!("{}: {reason}", flag(setting, value))
            }
            Some(vita::Error::InSetting { setting, value, .. }) => flag(setting, value),
            _ => e.to_string(),
        })
        .filter(|p| !p.is_empty())
        .fold(Vec::<String>::new(), |mut kept, p| {
            // A wrapper that already shows its cause's words (an OS error twice).
            if !kept.last().is_some_and(|last| last.ends_with(&p)) {
                kept.push(p);
            }
            kept
        });
    with_flags(&parts.join(": "))
}

/// Every long flag of every `vita` command (`max-frames`, `expert-dataset`, …).
fn flag_names() -> &'static std::collections::HashSet<String> {
    static NAMES: std::sync::OnceLock<std::collections::HashSet<String>> =
        std::sync::OnceLock::new();
    NAMES.get_or_init(|| {
        fn collect(cmd: &clap::Command, names: &mut std::collections::HashSet<String>) {
            names.extend(
                cmd.get_arguments()
                    .filter_map(|a| a.get_long().map(String::from)),
            );
            cmd.get_subcommands().for_each(|sub| collect(sub, names));
        }
        let mut names = std::collections::HashSet::new();
        collect(&crate::cli_command(), &mut names);
        names
    })
}

/// `text` with every setting the libraries name in backticks (`` `max_frames` ``, as their
/// plans call it) written as the flag that sets it (`--max-frames`); other backticked text
/// stays as it is: a command (`` `vita encode` ``), a file's field or column (`` field `id` ``,
/// `` column `seed` ``), a crate feature (`` its `lerobot` feature ``).
pub fn with_flags(text: &str) -> String {
    let pieces: Vec<&str> = text.split('`').collect();
    let mut out = String::with_capacity(text.len());
    for (i, piece) in pieces.iter().enumerate() {
        let quoted = i % 2 == 1 && i + 1 < pieces.len();
        let name = piece.replace('_', "-");
        let before = pieces[i - usize::from(quoted)].trim_end();
        let named_thing = before.ends_with("field")
            || before.ends_with("column")
            || pieces
                .get(i + 1)
                .is_some_and(|next| next.starts_with(" feature"));
        let is_flag = quoted
            && !named_thing
            && piece.starts_with(|c: char| c.is_ascii_lowercase())
            && piece
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
            && flag_names().contains(&name);
        match (quoted, is_flag) {
            (true, true) => out.push_str(&format!("--{name}")),
            (true, false) => out.push_str(&format!("`{piece}`")),
            (false, _) => {
                if i > 0 && i % 2 == 1 {
                    out.push('`'); // an unmatched backtick
                }
                out.push_str(piece);
            }
        }
    }
    out
}

/// `--setting value` (the value left out when empty).
fn flag(setting: &str, value: &str) -> String {
    let name = setting.replace('_', "-");
    match value.is_empty() {
        true => format!("--{name}"),
        false => format!("--{name} {value}"),
    }
}

/// Writes `text` to stdout; a closed pipe (`vita ... | head`) is not an error.
pub fn print_stdout(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// Prints `value` as pretty JSON followed by a newline.
pub fn print_json<T: Serialize>(value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).context(Internal(
        "a result could not be written as JSON (a bug: please report it)",
    ))?;
    text.push('\n');
    print_stdout(&text)
}

/// A text table: a header row and rows of cells, columns padded to their widest cell;
/// columns of numbers (or intervals) are right-aligned, the others left-aligned.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    let mut numeric = vec![true; header.len()];
    for row in rows {
        for (i, cell) in row.iter().enumerate().take(header.len()) {
            widths[i] = widths[i].max(cell.chars().count());
            numeric[i] &= cell.is_empty() || cell.starts_with('[') || cell.parse::<f64>().is_ok();
        }
    }
    let mut text = String::new();
    let header: Vec<String> = header.iter().map(|h| h.to_string()).collect();
    for row in std::iter::once(&header).chain(rows) {
        let cells: Vec<String> = row
            .iter()
            .zip(widths.iter().zip(&numeric))
            .map(|(cell, (&w, &right))| {
                if right {
                    format!("{cell:>w$}")
                } else {
                    format!("{cell:<w$}")
                }
            })
            .collect();
        text.push_str(cells.join("  ").trim_end());
        text.push('\n');
    }
    text
}

/// A metric value with four decimals, as the paper's tables print them.
pub fn fixed4(x: f64) -> String {
    format!("{x:.4}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_in_backticks_are_written_as_flags() {
        assert_eq!(
            with_flags("encode without `max_frames` (see `vita encode`), `expert_dataset` synth"),
            "encode without --max-frames (see `vita encode`), --expert-dataset synth"
        );
        // Not a flag of any command, an unmatched backtick, a file's field, a crate feature:
        // as they are.
        assert_eq!(
            with_flags("`no_such_flag` and a ` b"),
            "`no_such_flag` and a ` b"
        );
        assert_eq!(
            with_flags("no column `seed`, field `id`, its `lerobot` feature"),
            "no column `seed`, field `id`, its `lerobot` feature"
        );
    }

    #[test]
    fn table_aligns_columns() {
        let t = table(
            &["id", "voc", "note"],
            &[
                vec!["a".into(), "0.5".into(), "x".into()],
                vec!["long".into(), "-1".into(), "yz".into()],
            ],
        );
        assert_eq!(t, "id    voc  note\na     0.5  x\nlong   -1  yz\n");
    }

    /// An error that shows its cause's words and also returns it as its source.
    #[derive(Debug)]
    struct Shows(std::io::Error);

    impl std::fmt::Display for Shows {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "{}", self.0)
        }
    }

    impl std::error::Error for Shows {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn a_cause_shown_by_its_wrapper_is_not_repeated() {
        let os = std::io::Error::from_raw_os_error(30);
        let shown = os.to_string();
        let err = anyhow::Error::new(Shows(os)).context("out/store.json");
        assert_eq!(err.chain().count(), 3);
        assert_eq!(render(&err), format!("out/store.json: {shown}"));
    }
}
