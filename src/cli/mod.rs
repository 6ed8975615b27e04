//! The command line: one `Args` struct and one function per command, the flags' value types in
//! `flags`. Everything here parses, calls the library and prints; the work is in the library.

mod bench;
mod detect;
mod env;
mod flags;
mod report;
mod sweep;
mod train;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "deer",
    version = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("DEER_GIT_COMMIT"), ", dirty ", env!("DEER_GIT_DIRTY"), ")"),
    about = "DEER: experience replay for non-stationary environments (MuJoCo, SAC/TD3)"
)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// List the tasks with their observation and action dimensions.
    Tasks,
    /// Run the vector env under a config's physics schedule with a uniform random policy; log episodes.
    Collect(train::CollectArgs),
    /// Train SAC or TD3 from a config; writes a run directory with config, episodes, metrics, evals
    /// and a checkpoint (Ctrl-C stops with a checkpoint; --resume continues).
    Train(train::TrainArgs),
    /// Run a trained policy (RUN_DIR/policy.safetensors, or best_policy.safetensors) for
    /// deterministic episodes under any physics; prints the returns as JSON.
    Eval(train::EvalArgs),
    /// Run one episode from a given state with given actions and write every step (for parity checks).
    Rollout(env::RolloutArgs),
    /// Run DEER's change detector over a logged reward stream; prints the change points as JSON.
    /// With --null-steps, also the score's distribution on block-bootstrapped copies of the stream
    /// (its null under autocorrelation) and the threshold it calibrates.
    Detect(detect::DetectArgs),
    /// The main job: SAC learns InvertedDoublePendulum, then continues from that checkpoint three
    /// times, with PER, DEER at the paper's reading and DEER at the study's setting, through the same
    /// physics change; prints the change step, DEER's declared change points, each branch's return
    /// after the change and the held-out answer beside it (OUT/demo.json)
    Demo(train::DemoArgs),
    /// Configs: `deer config show` prints the resolved TOML with every default and a one-line note
    /// per key (the keys --set takes).
    Config {
        #[command(subcommand)]
        what: ConfigCmd,
    },
    /// Benchmarks; each prints one JSON object.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCmd,
    },
    /// Run an experiment grid (configs x axes x seeds) into OUT/<grid name>/<run id>/, J runs at a
    /// time; finished runs are skipped, interrupted ones resume from their checkpoints. With
    /// --emit slurm, write an sbatch array script instead (one array task per run).
    Sweep(sweep::SweepArgs),
    /// Figures (PNG) and tables (Markdown, CSV) from run directories: learning curves, the
    /// convergence table, ablations, detector traces, priority histograms, time per step.
    Report(report::ReportArgs),
    /// A calibration's selection rule: each setting's mean `after` over its runs, best first, as
    /// the `MEAN SEEDS NAME` lines of a selection file (a grid's `{ selection = FILE }` arm).
    Select(report::SelectArgs),
    /// One pre-registered family over several reports (a study's stages): the Table 4 rows each
    /// report gave a Holm p, Holm-adjusted again over all of them (OUT/family.md, family.csv).
    Family(report::FamilyArgs),
}

#[derive(Subcommand)]
enum ConfigCmd {
    /// Print a config with every default filled in, each key with its meaning and source
    Show(ConfigShowArgs),
}

#[derive(clap::Args)]
struct ConfigShowArgs {
    /// Config file (default: the built-in defaults, with env.task = "hopper-v4" and
    /// total_steps = 1000000 standing in for the two required keys)
    #[arg(long)]
    config: Option<PathBuf>,
    /// Overrides, e.g. --set replay.sampler=deer
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

/// `deer config show`
fn config_show(a: ConfigShowArgs) -> Result<ExitCode> {
    use deer::config::Config;
    let cfg = match &a.config {
        Some(p) => Config::load(p, &a.set)?,
        None => Config::parse("total_steps = 1000000\n[env]\ntask = \"hopper-v4\"\n", &a.set)?,
    };
    print!("{}", deer::config_docs::annotated(&cfg));
    Ok(ExitCode::SUCCESS)
}

/// Run one command; its exit code (130: stopped by a signal with a checkpoint).
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Tasks => env::tasks(),
        Cmd::Collect(a) => train::collect(a),
        Cmd::Train(a) => train::train(a),
        Cmd::Eval(a) => train::eval(a),
        Cmd::Rollout(a) => env::rollout(a),
        Cmd::Detect(a) => detect::detect(a),
        Cmd::Demo(a) => train::demo(a),
        Cmd::Config {
            what: ConfigCmd::Show(a),
        } => config_show(a),
        Cmd::Bench { what } => bench::bench(what),
        Cmd::Sweep(a) => sweep::sweep(a),
        Cmd::Report(a) => report::report(a),
        Cmd::Family(a) => report::family(a),
        Cmd::Select(a) => report::select(a),
    }
}

/// A long command's result on stdout. A closed stdout loses only this copy of it: the run has
/// finished and written it to its directory already (summary.json).
fn print_result(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{text}").and_then(|_| out.flush());
}

/// 130 (as a shell reports Ctrl-C) for a run stopped by a signal with a checkpoint, else success.
fn exit_code(interrupted: bool) -> ExitCode {
    if interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    }
}
