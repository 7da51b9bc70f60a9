//! The embedded local model: generation, scoring with a shared prompt cache, errors.

mod common;

use vigil_models::{FinishReason, LanguageModel, LocalModel, ModelError};

#[test]
fn answers_the_capital_of_france() {
    let lm = common::model();
    let prompt = LocalModel::chat_prompt("What is the capital of France? Answer in one sentence.");
    let g = lm.generate(&prompt, &[], 16, 0.0).unwrap();
    assert!(g.text.contains("Paris"), "{g:?}");
    assert!(g.tokens.unwrap() <= 16);
}

#[test]
fn generation_stops_at_stop_strings_and_budget() {
    let lm = common::model();
    let g = lm
        .generate("1, 2, 3, 4, 5,", &[" 8".to_string()], 20, 0.0)
        .unwrap();
    assert_eq!(g.finish_reason, FinishReason::Stop, "{g:?}");
    assert_eq!(g.text, " 6, 7,");
    let g = lm.generate("1, 2, 3, 4, 5,", &[], 3, 0.0).unwrap();
    assert_eq!(g.finish_reason, FinishReason::Length);
    assert_eq!(g.tokens, Some(3));
    let g = lm.generate("1, 2, 3", &[], 0, 0.0).unwrap();
    assert_eq!((g.text.as_str(), g.tokens), ("", Some(0)));
}

#[test]
fn sampling_is_seeded() {
    let lm = common::model();
    let a = lm.generate("Once upon a time", &[], 8, 1.0).unwrap();
    let b = lm.generate("Once upon a time", &[], 8, 1.0).unwrap();
    assert_eq!(a, b);
    assert!(matches!(
        lm.generate("x", &[], 4, -1.0),
        Err(ModelError::InvalidArgument {
            name: "temperature",
            ..
        })
    ));
}

#[test]
fn scores_prefer_the_plausible_continuation() {
    let lm = common::model();
    let prompt = "The capital of France is";
    let cands = vec![" Paris".to_string(), " a banana".to_string(), String::new()];
    let scored = lm.score_detailed(prompt, &cands).unwrap();
    assert!(scored[0].logprob > scored[1].logprob, "{scored:?}");
    assert!(scored[0].logprob < 0.0);
    assert_eq!(scored[1].tokens, vec![" a", " banana"]);
    let sum: f64 = scored[1].token_logprobs.iter().sum();
    assert!((sum - scored[1].logprob).abs() < 1e-9);
    // The empty continuation has probability one.
    assert_eq!(scored[2].logprob, 0.0);
    assert!(scored[2].tokens.is_empty());
}

#[test]
fn shared_prefix_scoring_equals_independent_scoring() {
    let lm = common::model();
    let tok = lm.tokenizer();
    let prompt = tok
        .encode("Available primitives: pick(a), place(a, b), pull(a, hook), push(a, hook, rack).\nExecuted action:")
        .unwrap();
    let conts: Vec<Vec<u32>> = [
        " pick(hook)",
        " place(red_box, rack)",
        " pull(blue_box, hook)",
    ]
    .iter()
    .map(|c| tok.encode(c).unwrap())
    .collect();
    let shared = lm.score_ids(&prompt, &conts, true).unwrap();
    let independent = lm.score_ids(&prompt, &conts, false).unwrap();
    for (s, i) in shared.iter().zip(&independent) {
        assert_eq!(s.len(), i.len());
        for ((ts, ls), (ti, li)) in s.iter().zip(i) {
            assert_eq!(ts, ti);
            assert!((ls - li).abs() < 1e-4, "{ls} vs {li}");
        }
    }
    // Feeding prompt + continuation in one pass gives the same log-probabilities as the cache.
    let mut all = prompt.clone();
    all.extend_from_slice(&conts[1]);
    let mut cache = vigil_models::llama::KvCache::new();
    let logits = lm
        .llama()
        .forward(
            &all[..all.len() - 1],
            &mut cache,
            vigil_models::llama::Logits::All,
        )
        .unwrap();
    let rows = vigil_models::llama::log_softmax_rows(&logits).unwrap();
    for (k, (tok_id, lp)) in shared[1].iter().enumerate() {
        let row = &rows[prompt.len() - 1 + k];
        assert!(
            (row[*tok_id as usize] - lp).abs() < 1e-3,
            "token {k}: {} vs {lp}",
            row[*tok_id as usize]
        );
    }
}

#[test]
fn empty_prompt_is_a_typed_error() {
    let lm = common::model();
    assert!(matches!(
        lm.score("", &["x".to_string()]),
        Err(ModelError::EmptyPrompt)
    ));
    assert!(matches!(
        lm.generate("", &[], 4, 0.0),
        Err(ModelError::EmptyPrompt)
    ));
}

#[test]
fn prefix_reuse_gives_the_scores_and_text_of_a_fresh_prefill() {
    use vigil_models::LanguageModel as _;
    let fresh = common::model().clone().with_prefix_reuse(false);
    let reusing = common::model().clone().with_prefix_reuse(true);
    let shared = "Available primitives: ['pick(a)', 'place(a, b)', 'pull(a, hook)', 'push(a, hook, rack)']\nObject relationships: ['on(red box, table)', 'on(rack, table)']\n";
    let prompts = [
        format!("{shared}Human instruction: put the red box on the rack.\nExecuted action:"),
        format!("{shared}Human instruction: put the red box on the table.\nExecuted action:"),
        format!("{shared}Executed action:"),
    ];
    let candidates = vec![
        " pick(red box)".to_string(),
        " place(red box, rack)".to_string(),
    ];
    for p in &prompts {
        let a = fresh.score(p, &candidates).unwrap();
        let b = reusing.score(p, &candidates).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-3, "{p:?}: fresh {x} vs reused {y}");
        }
        let ga = fresh.generate(p, &["\n".into()], 8, 0.0).unwrap();
        let gb = reusing.generate(p, &["\n".into()], 8, 0.0).unwrap();
        assert_eq!(ga.text, gb.text, "{p:?}");
    }
    let (reused, computed) = reusing.prefix_stats();
    assert!(
        reused > computed,
        "reused {reused} tokens, computed {computed}"
    );
    assert_eq!(fresh.prefix_stats(), (0, 0));
}
