//! The CLIP tokenizer: open_clip's cleaning, the CLIP BPE through the `tokenizers` crate,
//! start/end tokens, truncation and padding as `open_clip.tokenize`.

use std::path::{Path, PathBuf};

use tch::Tensor;

use crate::clean::clean_text;
use crate::error::{Error, Result};

/// `<|startoftext|>` (open_clip's `<start_of_text>`).
pub const SOT_TOKEN: i64 = 49406;
/// `<|endoftext|>` (open_clip's `<end_of_text>`).
pub const EOT_TOKEN: i64 = 49407;
/// open_clip pads with 0 (which is also the id of `!`; the text tower reads up to EOT).
pub const PAD_TOKEN: i64 = 0;

/// Turns task strings into `[B, context_length]` token ids, identical to `open_clip.tokenize`.
pub struct ClipTokenizer {
    inner: tokenizers::Tokenizer,
    path: PathBuf,
    context_length: usize,
}

impl std::fmt::Debug for ClipTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClipTokenizer")
            .field("path", &self.path)
            .field("context_length", &self.context_length)
            .finish()
    }
}

impl ClipTokenizer {
    /// Loads a Hugging Face `tokenizer.json` holding the CLIP BPE.
    pub fn from_file(path: &Path, context_length: usize) -> Result<Self> {
        let inner = tokenizers::Tokenizer::from_file(path).map_err(|e| Error::Tokenizer {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(ClipTokenizer {
            inner,
            path: path.to_path_buf(),
            context_length,
        })
    }

    /// The ids of one text: SOT, the BPE of the cleaned text, EOT, then padding with 0 to the
    /// context length; a longer text keeps SOT, the first `context_length - 2` tokens and EOT.
    pub fn encode(&self, text: &str) -> Result<Vec<i64>> {
        let cleaned = clean_text(text);
        let encoding =
            self.inner
                .encode(cleaned.as_str(), false)
                .map_err(|e| Error::Tokenizer {
                    path: self.path.clone(),
                    message: format!("cannot encode {text:?}: {e}"),
                })?;
        let body = encoding.get_ids();
        let keep = body.len().min(self.context_length - 2);
        let mut ids = Vec::with_capacity(self.context_length);
        ids.push(SOT_TOKEN);
        ids.extend(body[..keep].iter().map(|&id| i64::from(id)));
        ids.push(EOT_TOKEN);
        ids.resize(self.context_length, PAD_TOKEN);
        Ok(ids)
    }

    /// Token ids of a batch of texts.
    ///
    /// # Shapes
    /// `texts: B` → `[B, context_length]` i64 on the CPU.
    pub fn encode_batch(&self, texts: &[&str]) -> Result<Tensor> {
        let mut flat = Vec::with_capacity(texts.len() * self.context_length);
        for text in texts {
            flat.extend(self.encode(text)?);
        }
        Ok(Tensor::from_slice(&flat).view([texts.len() as i64, self.context_length as i64]))
    }

    /// The context length (77 for CLIP).
    pub fn context_length(&self) -> usize {
        self.context_length
    }
}
