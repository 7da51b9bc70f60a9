//! The local-model benchmark without the CLI (builds only vigil-models, e.g. to compare
//! `RUSTFLAGS="-C target-cpu=native"` builds in their own target directory).
//!
//! Run with: cargo run --release -p vigil-models --example bench_llm -- [f32|f16|quantized|mixed ...]
//! (`VIGIL_BENCH_REPEATS=N` sets the repeats, default 5).

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let formats: Vec<String> = std::env::args().skip(1).collect();
    let formats = if formats.is_empty() {
        vec!["f32".to_string()]
    } else {
        formats
    };
    let mut config = vigil_models::bench::BenchConfig::default();
    if let Some(r) = std::env::var("VIGIL_BENCH_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        config.repeats = r;
    }
    for f in formats {
        let local = vigil_models::LocalConfig {
            weights: f.parse()?,
            reuse_prefix: false,
            ..Default::default()
        };
        let model = vigil_models::LocalModel::from_config(&local)?;
        let r = vigil_models::bench::run(&model, &config)?;
        println!(
            "{f:>9}: prefill {:.0} tok/s | decode {:.1} tok/s | shared scoring {:.2}x one prefill | independent {:.2}x shared",
            r.prefill_tokens_per_sec.median,
            r.decode_tokens_per_sec.median,
            r.shared_over_prefill,
            r.independent_over_shared
        );
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}
