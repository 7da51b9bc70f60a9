//! The tokenizer of a GGUF model, built from the file's own metadata.
//!
//! SmolLM2's GGUF says `tokenizer.ggml.model = gpt2` and `tokenizer.ggml.pre = smollm`. candle's
//! `TokenizerFromGguf` does not know `smollm` and falls back to the GPT-2 default pre-tokenizer, which
//! adds a prefix space and groups digits: its ids differ from the reference tokenizer's on leading
//! spaces and numbers. The reference (SmolLM2's `tokenizer.json`) pre-tokenizes with
//! `Sequence[Digits(individual_digits=true), ByteLevel(add_prefix_space=false, trim_offsets=true,
//! use_regex=true)]`; [`GgufTokenizer`] builds exactly that, so its ids match the reference
//! (checked against the Python `tokenizers` library by `tests/tokenizer.rs`).

use candle_core::quantized::gguf_file::{Content, Value};
use tokenizers::decoders::byte_level::ByteLevel as ByteLevelDecoder;
use tokenizers::models::bpe::{BPE, Vocab};
use tokenizers::pre_tokenizers::PreTokenizerWrapper;
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::pre_tokenizers::digits::Digits;
use tokenizers::pre_tokenizers::sequence::Sequence;
use tokenizers::{AddedToken, Tokenizer};

use crate::{ModelError, Result};

/// GGUF token type of control tokens (`<|im_start|>`, `<|endoftext|>`, ...).
const TOKEN_TYPE_CONTROL: u32 = 3;
/// GGUF token type of user-defined tokens.
const TOKEN_TYPE_USER_DEFINED: u32 = 4;

/// A byte-level BPE tokenizer built from GGUF metadata, with the model's special tokens.
#[derive(Debug, Clone)]
pub struct GgufTokenizer {
    inner: Tokenizer,
    /// The end-of-sequence token (`tokenizer.ggml.eos_token_id`).
    eos_id: Option<u32>,
    /// Ids of the control tokens (never produced by encoding ordinary text).
    special_ids: Vec<u32>,
}

fn md<'a>(ct: &'a Content, key: &str) -> Result<&'a Value> {
    ct.metadata
        .get(key)
        .ok_or_else(|| ModelError::Tokenizer(format!("missing GGUF metadata `{key}`")))
}

fn strings(ct: &Content, key: &str) -> Result<Vec<String>> {
    let values = md(ct, key)?
        .to_vec()
        .map_err(|e| ModelError::Tokenizer(format!("`{key}`: {e}")))?;
    values
        .iter()
        .map(|v| {
            v.to_string()
                .cloned()
                .map_err(|e| ModelError::Tokenizer(format!("`{key}`: {e}")))
        })
        .collect()
}

fn as_u32(v: &Value) -> Option<u32> {
    match v {
        Value::U8(x) => Some(u32::from(*x)),
        Value::U16(x) => Some(u32::from(*x)),
        Value::U32(x) => Some(*x),
        Value::U64(x) => u32::try_from(*x).ok(),
        Value::I8(x) => u32::try_from(*x).ok(),
        Value::I16(x) => u32::try_from(*x).ok(),
        Value::I32(x) => u32::try_from(*x).ok(),
        Value::I64(x) => u32::try_from(*x).ok(),
        _ => None,
    }
}

/// SmolLM2's pre-tokenizer: single digits, then byte-level with the GPT-2 regex and no prefix space.
pub fn smollm_pre_tokenizer() -> PreTokenizerWrapper {
    Sequence::new(vec![
        Digits::new(true).into(),
        ByteLevel::new(false, true, true).into(),
    ])
    .into()
}

impl GgufTokenizer {
    /// Builds the tokenizer from a GGUF file's metadata (`tokenizer.ggml.*`). Only `gpt2` (byte-level
    /// BPE) tokenizers are supported; the pre-tokenizer is SmolLM2's (see the module docs) for `smollm`
    /// and for any other `pre`, which is logged.
    ///
    /// # Errors
    /// [`ModelError::Tokenizer`] for missing metadata or a non-gpt2 tokenizer.
    pub fn from_gguf(ct: &Content) -> Result<Self> {
        let model = md(ct, "tokenizer.ggml.model")?
            .to_string()
            .map_err(|e| ModelError::Tokenizer(e.to_string()))?;
        if model != "gpt2" {
            return Err(ModelError::Tokenizer(format!(
                "tokenizer model `{model}` is not supported (only gpt2 byte-level BPE)"
            )));
        }
        if let Some(pre) = ct
            .metadata
            .get("tokenizer.ggml.pre")
            .and_then(|v| v.to_string().ok())
            && pre != "smollm"
        {
            tracing::warn!(pre, "unknown GGUF pre-tokenizer; using SmolLM2's");
        }
        let tokens = strings(ct, "tokenizer.ggml.tokens")?;
        let merges: Vec<(String, String)> = strings(ct, "tokenizer.ggml.merges")?
            .into_iter()
            .map(|m| {
                m.split_once(' ')
                    .map(|(a, b)| (a.to_string(), b.to_string()))
                    .ok_or_else(|| ModelError::Tokenizer(format!("invalid merge `{m}`")))
            })
            .collect::<Result<_>>()?;
        let vocab: Vocab = tokens
            .iter()
            .enumerate()
            .map(|(i, t)| (t.clone(), i as u32))
            .collect();
        let bpe = BPE::builder()
            .vocab_and_merges(vocab, merges)
            .build()
            .map_err(|e| ModelError::Tokenizer(e.to_string()))?;
        let mut inner = Tokenizer::new(bpe);
        inner.with_pre_tokenizer(Some(smollm_pre_tokenizer()));
        inner.with_decoder(Some(ByteLevelDecoder::default()));

        let mut special_ids = Vec::new();
        if let Some(Value::Array(types)) = ct.metadata.get("tokenizer.ggml.token_type") {
            for (id, ty) in types.iter().enumerate() {
                if matches!(
                    as_u32(ty),
                    Some(TOKEN_TYPE_CONTROL | TOKEN_TYPE_USER_DEFINED)
                ) {
                    special_ids.push(id as u32);
                }
            }
        }
        let specials: Vec<AddedToken> = special_ids
            .iter()
            .filter_map(|&id| tokens.get(id as usize))
            .map(|t| AddedToken::from(t.clone(), true))
            .collect();
        inner
            .add_special_tokens(specials)
            .map_err(|e| ModelError::Tokenizer(e.to_string()))?;
        let eos_id = ct
            .metadata
            .get("tokenizer.ggml.eos_token_id")
            .and_then(as_u32);
        Ok(Self {
            inner,
            eos_id,
            special_ids,
        })
    }

    /// Token ids of `text`. Special tokens written in the text (`<|im_start|>`) become their ids; no
    /// BOS/EOS is added.
    ///
    /// # Errors
    /// [`ModelError::Tokenizer`] (not expected for valid UTF-8 text).
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        let enc = self
            .inner
            .encode(text, false)
            .map_err(|e| ModelError::Tokenizer(format!("encoding {text:?}: {e}")))?;
        Ok(enc.get_ids().to_vec())
    }

    /// The text of `ids`, special tokens included.
    ///
    /// # Errors
    /// [`ModelError::Tokenizer`] for ids outside the vocabulary.
    pub fn decode(&self, ids: &[u32]) -> Result<String> {
        self.inner
            .decode(ids, false)
            .map_err(|e| ModelError::Tokenizer(format!("decoding {ids:?}: {e}")))
    }

    /// The text of one token (its bytes decoded lossily: a token can hold part of a UTF-8 character).
    pub fn token_text(&self, id: u32) -> String {
        self.inner
            .id_to_token(id)
            .map(|t| {
                let bytes: Vec<u8> = t.chars().filter_map(byte_of_char).collect();
                String::from_utf8_lossy(&bytes).into_owned()
            })
            .unwrap_or_default()
    }

    /// The end-of-sequence token id.
    pub fn eos_id(&self) -> Option<u32> {
        self.eos_id
    }

    /// Ids of the control tokens.
    pub fn special_ids(&self) -> &[u32] {
        &self.special_ids
    }

    /// Vocabulary size, special tokens included.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// The underlying `tokenizers` tokenizer.
    pub fn inner(&self) -> &Tokenizer {
        &self.inner
    }
}

/// The byte a GPT-2 byte-level character stands for (the inverse of `bytes_to_unicode`); a character
/// outside that alphabet (a special token's own text) maps to its UTF-8 bytes' first byte only when
/// ASCII.
fn byte_of_char(c: char) -> Option<u8> {
    let cp = c as u32;
    // Printable bytes map to themselves.
    if (0x21..=0x7e).contains(&cp) || (0xa1..=0xac).contains(&cp) || (0xae..=0xff).contains(&cp) {
        return Some(cp as u8);
    }
    // The other 68 bytes map to U+0100.. in byte order.
    if (0x100..0x100 + 68).contains(&cp) {
        let n = (cp - 0x100) as usize;
        return (0u8..=255)
            .filter(|b| !((0x21..=0x7e).contains(b) || (0xa1..=0xac).contains(b) || *b >= 0xae))
            .nth(n);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::byte_of_char;

    #[test]
    fn byte_level_alphabet_inverts() {
        assert_eq!(byte_of_char('a'), Some(b'a'));
        assert_eq!(byte_of_char('\u{120}'), Some(b' '));
        assert_eq!(byte_of_char('\u{10a}'), Some(b'\n'));
        assert_eq!(byte_of_char('\u{100}'), Some(0));
    }
}
