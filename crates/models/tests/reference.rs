//! vigil's candle model against an independent NumPy implementation of the same GGUF
//! (scripts/llm/numpy_reference.py): next-token top-1 agreement over 20 prompts and the
//! log-probabilities of scored continuations.

mod common;

use serde::Deserialize;
use vigil_models::llama::{argmax, log_softmax};

#[derive(Deserialize)]
struct Prompt {
    text: String,
    ids: Vec<u32>,
    top5: Vec<(u32, f64)>,
}

#[derive(Deserialize)]
struct Scored {
    prompt: String,
    candidate: String,
    ids: Vec<u32>,
    logprob: f64,
}

#[derive(Deserialize)]
struct Fixture {
    prompts: Vec<Prompt>,
    scored: Vec<Scored>,
}

fn fixture() -> Fixture {
    serde_json::from_str(include_str!("fixtures/reference_logits.json")).unwrap()
}

#[test]
fn next_token_agrees_with_the_numpy_reference() {
    let lm = common::model();
    let fixture = fixture();
    assert_eq!(fixture.prompts.len(), 20);
    let mut agree = 0;
    let mut max_diff = 0f64;
    for p in &fixture.prompts {
        let ids = lm.tokenizer().encode(&p.text).unwrap();
        assert_eq!(ids, p.ids, "tokens of {:?}", p.text);
        let (_, logits) = lm.prefill(&ids).unwrap();
        let lp = log_softmax(&logits);
        if argmax(&logits) as u32 == p.top5[0].0 {
            agree += 1;
        }
        for &(id, ref_lp) in &p.top5 {
            max_diff = max_diff.max((lp[id as usize] - ref_lp).abs());
        }
    }
    let agreement = agree as f64 / fixture.prompts.len() as f64;
    println!(
        "top-1 agreement {agree}/20, max |logprob diff| over the reference top-5: {max_diff:.2e}"
    );
    assert!(agreement >= 0.95, "top-1 agreement {agreement}");
    assert!(max_diff < 1e-3, "max logprob diff {max_diff}");
}

#[test]
fn scored_continuations_agree_with_the_numpy_reference() {
    let lm = common::model();
    let mut max_diff = 0f64;
    for s in &fixture().scored {
        assert_eq!(lm.tokenizer().encode(&s.candidate).unwrap(), s.ids);
        let got =
            vigil_models::LanguageModel::score(lm, &s.prompt, std::slice::from_ref(&s.candidate))
                .unwrap()[0];
        println!("{:>9.4} (numpy {:>9.4}) {:?}", got, s.logprob, s.candidate);
        max_diff = max_diff.max((got - s.logprob).abs());
    }
    println!("max |summed logprob diff|: {max_diff:.2e}");
    assert!(max_diff < 1e-3, "max summed logprob diff {max_diff}");
}
