//! `eeac tune-pid`: retune the PID gains by coordinate search on the step
//! suite, and print them as a `[pid]` section.

use anyhow::Result;
use clap::Args;
use eeac_common::eval;
use eeac_common::pid::PidGains;
use eeac_common::validate::Preset;

use crate::options::ConfigArgs;

/// `eeac tune-pid` flags.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Configuration (airframe, task timing; the suite is always `step`).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Gain preset to start from.
    #[arg(long, default_value = "gymfc")]
    pub start: String,
    /// Episodes per objective evaluation.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub episodes: u32,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rounds of the coordinate search over all nine gains.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub rounds: u32,
}

/// Runs `eeac tune-pid`.
pub fn exec(args: TuneArgs) -> Result<()> {
    let config = args.config.load()?;
    let start = PidGains::preset(&args.start)?;
    eprintln!(
        "tuning from `{}` on the step suite: {} episodes per evaluation, seed {}, {} rounds",
        start.name, args.episodes, args.seed, args.rounds
    );
    let mut last_best = f64::INFINITY;
    let report =
        eval::tune_pid(&config, start, args.episodes as usize, args.seed, args.rounds as usize, &mut |n, best| {
            if best < last_best {
                eprintln!("  evaluation {n:4}: best MAE {best:.4} rad/s");
                last_best = best;
            }
        })?;
    let g = &report.gains;
    eprintln!(
        "MAE {:.4} -> {:.4} rad/s after {} evaluations",
        report.start_mae_rad_s, report.best_mae_rad_s, report.evaluations
    );
    println!("[pid]");
    println!("name = \"tuned\"");
    for (axis, gains) in [("roll", g.roll), ("pitch", g.pitch), ("yaw", g.yaw)] {
        println!("{axis} = [{:.6}, {:.6}, {:.6}]", gains[0], gains[1], gains[2]);
    }
    println!("output_scale = {}", g.output_scale);
    println!("throttle = {}", g.throttle);
    println!("integral_limit = {}", g.integral_limit);
    Ok(())
}
