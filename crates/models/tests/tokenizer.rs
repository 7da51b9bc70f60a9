//! vigil's GGUF tokenizer against the reference (Python `tokenizers` with SmolLM2's pre-tokenizer):
//! the fixture comes from scripts/llm/tokenizer_reference.py.

mod common;

use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    text: String,
    ids: Vec<u32>,
    naive_gpt2_ids: Vec<u32>,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn fixture() -> Fixture {
    serde_json::from_str(include_str!("fixtures/tokenizer_reference.json")).unwrap()
}

#[test]
fn ids_match_the_reference_tokenizer() {
    let tok = common::model().tokenizer();
    let fixture = fixture();
    assert!(fixture.cases.len() >= 20);
    for case in &fixture.cases {
        assert_eq!(
            tok.encode(&case.text).unwrap(),
            case.ids,
            "encoding {:?}",
            case.text
        );
    }
    // The fixture covers the cases a naive GPT-2 byte-level split gets wrong.
    assert!(
        fixture
            .cases
            .iter()
            .filter(|c| c.ids != c.naive_gpt2_ids)
            .count()
            >= 10
    );
}

#[test]
fn round_trips_are_exact() {
    let tok = common::model().tokenizer();
    for case in &fixture().cases {
        let ids = tok.encode(&case.text).unwrap();
        assert_eq!(tok.decode(&ids).unwrap(), case.text);
    }
}

#[test]
fn chat_markers_are_single_tokens() {
    let tok = common::model().tokenizer();
    assert_eq!(tok.encode("<|im_start|>user").unwrap(), vec![1, 4093]);
    assert_eq!(tok.eos_id(), Some(2));
    assert_eq!(tok.vocab_size(), 49_152);
    assert_eq!(tok.token_text(4093), "user");
    assert_eq!(tok.token_text(2899), " leading");
}
