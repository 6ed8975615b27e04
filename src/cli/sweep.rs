//! `deer sweep`: a grid locally, one run of it, its list, or a Slurm array script.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};

use deer::experiments::grid::{Grid, parse_seeds};
use deer::experiments::sweep;

use super::exit_code;
use super::flags::EmitArg;

#[derive(clap::Args)]
pub struct SweepArgs {
    /// Grid file, e.g. configs/quick/main.toml
    grid: PathBuf,
    /// Seeds, e.g. 0,1,2 or 0-4
    #[arg(long, default_value = "0")]
    seeds: String,
    /// Runs at a time (local runs)
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Parent folder of the grid's folder of run directories
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Write OUT/<grid name>/sweep.sbatch for Slurm instead of running
    #[arg(long, value_enum)]
    emit: Option<EmitArg>,
    /// Slurm: CPUs per array task
    #[arg(long = "cpus-per-task", alias = "slurm-cpus", default_value_t = 2)]
    slurm_cpus: usize,
    /// Slurm: time limit per array task ([days-]hours:minutes:seconds)
    #[arg(long = "time", alias = "slurm-time", default_value = "48:00:00")]
    slurm_time: String,
    /// Slurm: generic resources per array task, e.g. gpu:1 (a GPU host's DEER refreshes and wgpu)
    #[arg(long)]
    gres: Option<String>,
    /// Slurm: partition
    #[arg(long)]
    partition: Option<String>,
    /// Slurm: account to charge
    #[arg(long)]
    account: Option<String>,
    /// Run only this run (its index in runs.tsv, as a Slurm array task does, or its id) in this
    /// process
    #[arg(long, conflicts_with = "emit")]
    only: Option<String>,
    /// List the runs and their state, run nothing
    #[arg(long, conflicts_with_all = ["emit", "only"])]
    list: bool,
}

/// `deer sweep`
pub fn sweep(a: SweepArgs) -> Result<ExitCode> {
    let grid = Grid::load(&a.grid, &parse_seeds(&a.seeds)?)?;
    if a.list {
        for (i, r) in grid
            .trunk
            .iter()
            .flat_map(|t| t.runs.iter().map(move |r| (t, r)))
            .enumerate()
        {
            match sweep::state(&sweep::run_dir(&a.out, r.0, r.1), r.1) {
                Ok(st) => println!("trunk {i}\t{}\t{st:?}", r.1.id),
                Err(e) => println!("trunk {i}\t{}\tRefused: {e:#}", r.1.id),
            }
        }
        for (i, r) in grid.runs.iter().enumerate() {
            match sweep::state(&sweep::run_dir(&a.out, &grid, r), r) {
                Ok(st) => println!("{i}\t{}\t{st:?}", r.id),
                Err(e) => println!("{i}\t{}\tRefused: {e:#}", r.id),
            }
        }
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(EmitArg::Slurm) = a.emit {
        let opts = sweep::SlurmOptions {
            cpus: a.slurm_cpus,
            time: a.slurm_time,
            gres: a.gres,
            partition: a.partition,
            account: a.account,
        };
        let (path, submit) = sweep::slurm_scripts(&grid, &a.seeds, &a.out, &opts)?;
        eprintln!("{} runs; submit with: {submit}", grid.runs.len());
        println!("{}", path.display());
        return Ok(ExitCode::SUCCESS);
    }
    deer::signals::install();
    if let Some(only) = a.only {
        let spec = sweep::find(&grid, &only)?;
        let (_, interrupted) = sweep::run_one(&a.out, &grid, spec)?;
        return Ok(exit_code(interrupted));
    }
    let s = sweep::sweep_local(&grid, &a.seeds, &a.out, a.jobs)?;
    super::print_result(&serde_json::to_string_pretty(&serde_json::json!({
        "grid": grid.name,
        "runs": grid.runs.len(),
        "skipped_finished": s.skipped.len(),
        "finished": s.finished,
        "resumed_and_finished": s.resumed,
        "failed": s.failed.iter().map(|(id, why)| format!("{id}: {why}")).collect::<Vec<_>>(),
        "interrupted": s.interrupted,
    }))?);
    if !s.failed.is_empty() {
        bail!(
            "{} of {} runs failed (grid {}'s {} and {} trunks; their logs are next to their run directories)",
            s.failed.len(),
            grid.runs.len() + s.trunks,
            grid.name,
            grid.runs.len(),
            s.trunks
        );
    }
    Ok(exit_code(s.interrupted))
}
