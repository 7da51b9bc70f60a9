//! `vigil bench dp`: diffusion-policy batch sampling and training throughput, against PyTorch running
//! the same network, scheduler and batch in the same run (`vigil_policy::bench`).

use std::process::ExitCode;

use crate::util::print_json;

/// `vigil bench dp` options.
#[derive(Debug, clap::Args)]
pub struct DpArgs {
    /// U-Net channels per level.
    #[arg(long, default_value = "32,64,128", value_delimiter = ',')]
    down_dims: Vec<usize>,
    /// Diffusion-step embedding width.
    #[arg(long, default_value_t = 128)]
    dsed: usize,
    /// Chunks sampled per inference step.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Samplers to time, comma-separated (`ddpm`, `ddim-K`).
    #[arg(long, default_value = "ddpm,ddim-16,ddim-10", value_delimiter = ',')]
    samplers: Vec<String>,
    /// Minibatch of the training-step timing (0 skips it).
    #[arg(long, default_value_t = 64)]
    train_batch: usize,
    /// Timings per measurement; medians are reported.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    #[command(flatten)]
    torch: crate::bench::TorchArgs,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `vigil bench dp`.
pub fn run(args: &DpArgs) -> anyhow::Result<ExitCode> {
    let torch_python = args.torch.python();
    let report = vigil_policy::bench::bench_dp(&vigil_policy::bench::DpBenchOptions {
        down_dims: args.down_dims.clone(),
        dsed: args.dsed,
        batch: args.batch,
        samplers: args.samplers.clone(),
        train_batch: args.train_batch,
        repeats: args.repeats,
        torch_python,
    })?;
    if args.json {
        print_json(&report)?;
    } else {
        println!("{report}");
    }
    Ok(ExitCode::SUCCESS)
}
