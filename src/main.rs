//! The `deer` command line (commands and flags in `cli/`).

mod cli;

use std::process::ExitCode;

use clap::Parser;

/// The `log` crate's records (MuJoCo's, through mujoco-rs's hook, and wgpu's) as tracing events.
struct LogToTracing;

impl log::Log for LogToTracing {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::Level::Warn
    }
    fn log(&self, r: &log::Record) {
        if !self.enabled(r.metadata()) {
            return;
        }
        match r.level() {
            log::Level::Error => tracing::error!(source = r.target(), "{}", r.args()),
            _ => tracing::warn!(source = r.target(), "{}", r.args()),
        }
    }
    fn flush(&self) {}
}

/// Diagnostics on stderr at warn level (`DEER_LOG=info` etc. for more of deer's own): MuJoCo's and
/// wgpu's warnings included, so stdout stays clean for CSV and JSON.
fn init_diagnostics() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("DEER_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(filter)
        .try_init();
    if log::set_logger(&LogToTracing).is_ok() {
        log::set_max_level(log::LevelFilter::Warn);
    }
    // SAFETY: no other thread uses MuJoCo yet.
    unsafe { mujoco_rs::prelude::install_logging_hook() };
}

/// Mesa's Vulkan driver (lavapipe) prints "XDG_RUNTIME_DIR is invalid or not set" whenever wgpu
/// enumerates adapters on a machine without a desktop session: give this process a private runtime
/// folder when it has none, so commands that only probe for a GPU print nothing.
fn quiet_mesa() {
    let ok = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if ok {
        return;
    }
    // SAFETY: getuid has no side effects.
    let dir = std::env::temp_dir().join(format!("deer-runtime-{}", unsafe { libc::getuid() }));
    if std::fs::create_dir_all(&dir).is_ok() {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
        // SAFETY: called first thing in main, before any other thread exists.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
    }
}

/// A closed stdout (`deer tasks | head -1`) ends the process quietly, as for other command-line
/// tools, instead of a panic with a backtrace from `println!`.
fn default_sigpipe() {
    // SAFETY: called first thing in main, before any other thread exists.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
}

/// mimalloc instead of glibc's malloc: a gradient step allocates and frees a few hundred tensors
/// of 1-256 KiB, and glibc's free lists were 5 % of its CPU time (docs/training.md, "Speed").
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    default_sigpipe();
    quiet_mesa();
    init_diagnostics();
    match cli::run(cli::Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
