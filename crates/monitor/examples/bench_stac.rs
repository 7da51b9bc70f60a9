//! Prints the STAC scorer's per-call timings as JSON.
//!
//! Run with: `cargo run --release -p vigil-monitor --example bench_stac -- [BATCH] [REPEATS]`
//! (defaults 256 and 50; h = 16, k = 8, A = 2, so d = 16). Compare with
//! `scripts/monitor/stac_reference.py --bench`.

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let batch = args.next().map_or(Ok(256), |s| s.parse())?;
    let repeats = args.next().map_or(Ok(50), |s| s.parse())?;
    let report = vigil_monitor::bench_stac(batch, 16, 8, 2, repeats, 0)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
