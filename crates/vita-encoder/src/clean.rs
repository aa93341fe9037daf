//! open_clip's text cleaning before BPE: `ftfy.fix_text`, `html.unescape` twice, whitespace
//! collapse, lower case (`open_clip.tokenizer._clean_lower`).
//!
//! ftfy is reproduced for what it does to text that is already valid Unicode: HTML entities
//! (when the text has no `<`), C1 controls read as Windows-1252, Latin ligatures, full-width
//! ASCII, curly quotes, line breaks, control characters, NFC. Not reproduced: ftfy's repair of
//! mojibake (text decoded with the wrong codec, e.g. `Ã©` for `é`) — the one documented
//! difference from open_clip's token ids.

use unicode_normalization::UnicodeNormalization;

/// Cleans `text` exactly as open_clip does before tokenizing (see the module doc for the one
/// exception).
pub fn clean_text(text: &str) -> String {
    let fixed = fix_text(text);
    let unescaped = htmlize::unescape(htmlize::unescape(&fixed).as_ref()).into_owned();
    // `" ".join(text.split())` with Python's notion of whitespace, then lower case.
    let words: Vec<&str> = unescaped
        .split(is_python_space)
        .filter(|w| !w.is_empty())
        .collect();
    words.join(" ").to_lowercase()
}

/// `str.isspace()` in Python: Unicode White_Space plus the separators U+001C..U+001F.
fn is_python_space(c: char) -> bool {
    c.is_whitespace() || ('\u{1c}'..='\u{1f}').contains(&c)
}

/// The steps of `ftfy.fix_text` (ftfy 6 defaults, in its order) that apply to valid text.
fn fix_text(text: &str) -> String {
    let text = if text.contains('<') {
        text.to_string()
    } else {
        unescape_ftfy_entities(text)
    };
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        let c = c1_as_windows_1252(c);
        if let Some(lig) = latin_ligature(c) {
            out.push_str(lig);
            continue;
        }
        if ('\u{ff01}'..='\u{ffef}').contains(&c) {
            // ftfy's `fix_character_width`: full- and half-width forms to their NFKC.
            out.extend(std::iter::once(c).nfkc());
            continue;
        }
        let c = match c {
            '\u{3000}' => ' ',
            '\u{02bc}' | '\u{2018}'..='\u{201b}' => '\'',
            '\u{201c}'..='\u{201f}' => '"',
            '\r' => {
                if chars.peek() == Some(&'\n') {
                    chars.next();
                }
                '\n'
            }
            '\u{2028}' | '\u{2029}' | '\u{85}' => '\n',
            c => c,
        };
        if !is_ftfy_control(c) {
            out.push(c);
        }
    }
    out.nfc().collect()
}

/// ftfy's `unescape_html`: only `&...;` entities of up to 24 characters are replaced.
fn unescape_ftfy_entities(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(amp) = rest.find('&') {
        out.push_str(&rest[..amp]);
        let tail = &rest[amp..];
        let after = &tail[1..];
        let hash = usize::from(after.starts_with('#'));
        let alnum = after[hash..]
            .bytes()
            .take_while(u8::is_ascii_alphanumeric)
            .count();
        if (1..=24).contains(&alnum) && after[hash + alnum..].starts_with(';') {
            let len = 1 + hash + alnum + 1;
            out.push_str(&htmlize::unescape(&tail[..len]));
            rest = &tail[len..];
        } else {
            out.push('&');
            rest = after;
        }
    }
    out.push_str(rest);
    out
}

/// ftfy's `fix_c1_controls`: U+0080..U+009F are read as the Windows-1252 bytes they were.
fn c1_as_windows_1252(c: char) -> char {
    const MAP: [char; 32] = [
        '\u{20ac}', '\u{81}', '\u{201a}', '\u{192}', '\u{201e}', '\u{2026}', '\u{2020}',
        '\u{2021}', '\u{2c6}', '\u{2030}', '\u{160}', '\u{2039}', '\u{152}', '\u{8d}', '\u{17d}',
        '\u{8f}', '\u{90}', '\u{2018}', '\u{2019}', '\u{201c}', '\u{201d}', '\u{2022}', '\u{2013}',
        '\u{2014}', '\u{2dc}', '\u{2122}', '\u{161}', '\u{203a}', '\u{153}', '\u{9d}', '\u{17e}',
        '\u{178}',
    ];
    match c {
        '\u{80}'..='\u{9f}' => MAP[c as usize - 0x80],
        c => c,
    }
}

/// ftfy's `fix_latin_ligatures`.
fn latin_ligature(c: char) -> Option<&'static str> {
    Some(match c {
        'Ĳ' => "IJ",
        'ĳ' => "ij",
        'ŉ' => "ʼn",
        'Ǳ' => "DZ",
        'ǲ' => "Dz",
        'ǳ' => "dz",
        'Ǆ' => "DŽ",
        'ǅ' => "Dž",
        'ǆ' => "dž",
        'Ǉ' => "LJ",
        'ǈ' => "Lj",
        'ǉ' => "lj",
        'Ǌ' => "NJ",
        'ǋ' => "Nj",
        'ǌ' => "nj",
        'ﬀ' => "ff",
        'ﬁ' => "fi",
        'ﬂ' => "fl",
        'ﬃ' => "ffi",
        'ﬄ' => "ffl",
        'ﬅ' => "ſt",
        'ﬆ' => "st",
        _ => return None,
    })
}

/// ftfy's `remove_control_chars` set.
fn is_ftfy_control(c: char) -> bool {
    matches!(c,
        '\u{0}'..='\u{8}' | '\u{b}' | '\u{e}'..='\u{1f}' | '\u{7f}'
        | '\u{206a}'..='\u{206f}' | '\u{feff}' | '\u{fff9}'..='\u{fffc}')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cleans_like_open_clip() {
        assert_eq!(
            clean_text("  Put the  RED\tblock\n in the bowl "),
            "put the red block in the bowl"
        );
        assert_eq!(
            clean_text("pick &amp; place &lt;cup&gt;"),
            "pick & place <cup>"
        );
        assert_eq!(
            clean_text("“Open” the drawer’s handle"),
            "\"open\" the drawer's handle"
        );
        assert_eq!(clean_text("ﬁnd the ＣＵＰ"), "find the cup");
    }
}
