//! `reachpose`: posture prediction from the command line (INTERFACES.md section 3).
//!
//! Exit codes: 0 when every posture was answered (whatever its status), 2 for bad input
//! (one line on stderr naming the field, file or CSV line), 1 for an internal failure.

mod args;
mod commands;
mod csv_input;
mod error;
mod export;
mod model_source;
mod output;
mod output_file;

use std::panic::{self, AssertUnwindSafe};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use clap::error::ErrorKind;

use args::{Cli, Command};
use error::{BAD_INPUT, CliResult, INTERNAL_FAILURE, report, single_line};

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(error) => return clap_error(error),
    };
    remove_temporaries_on_interrupt();
    // A panic is a bug, never the user's fault: say so on one line and exit 1. Several
    // worker threads may panic; the first one's message is the one line.
    static PANICKED: AtomicBool = AtomicBool::new(false);
    panic::set_hook(Box::new(|info| {
        if PANICKED.swap(true, Ordering::SeqCst) {
            return;
        }
        let location = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let payload = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".to_string());
        report(&format!(
            "error: internal failure (a bug in reachpose): {}{location}",
            single_line(&payload)
        ));
    }));
    match panic::catch_unwind(AssertUnwindSafe(|| run(&cli))) {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(error @ error::CliError::OutputClosed)) => ExitCode::from(error.exit_code()),
        Ok(Err(error)) => {
            report(&error.one_line());
            ExitCode::from(error.exit_code())
        }
        // The hook has already printed the message.
        Err(_) => ExitCode::from(INTERNAL_FAILURE),
    }
}

/// On SIGINT, SIGTERM or SIGHUP: remove the temporary files being written, say so, and
/// end by the signal itself (so that a calling shell script stops too; an exit status of
/// 130 had let it go on). A signal the process was started ignoring (`nohup`, a
/// background job's Ctrl-C) stays ignored.
fn remove_temporaries_on_interrupt() {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let watched: Vec<i32> = [SIGINT, SIGTERM, SIGHUP]
        .into_iter()
        .filter(|&signal| !ignored(signal))
        .collect();
    // Without the handler thread the signal ends the process as before, only untidily.
    let Ok(mut signals) = signal_hook::iterator::Signals::new(&watched) else {
        return;
    };
    std::thread::spawn(move || {
        if let Some(signal) = signals.forever().next() {
            let removed = output_file::remove_temporaries();
            report(if removed > 0 {
                "error: interrupted; the unfinished output files were removed and the files \
                 they were to replace are as they were"
            } else {
                "error: interrupted"
            });
            let _ = signal_hook::low_level::emulate_default_handler(signal);
            std::process::exit(128 + signal);
        }
    });
}

/// Whether `signal` is set to be ignored (as `nohup` sets SIGHUP).
fn ignored(signal: i32) -> bool {
    // SAFETY: sigaction with a null new action only reads the current one into `current`,
    // a zeroed sigaction owned by this frame.
    unsafe {
        let mut current: libc::sigaction = std::mem::zeroed();
        libc::sigaction(signal, std::ptr::null(), &mut current) == 0
            && current.sa_sigaction == libc::SIG_IGN
    }
}

fn run(cli: &Cli) -> CliResult<()> {
    match &cli.command {
        Command::Model(args) => commands::model::run(args),
        Command::Solve(args) => commands::solve::run(args),
        Command::SolveBatch(args) => commands::solve_batch::run(args),
        Command::Paper(args) => commands::paper::run(args),
        Command::PoseScene(args) => commands::pose_scene::run(args),
    }
}

/// Help and version go to stdout (exit 0). A usage error is reported on one line (exit
/// 2): clap's message (for a bad choice with its possible values), pointing to `--help`
/// for the usage clap would print below it; no subcommand at all prints the help.
fn clap_error(error: clap::Error) -> ExitCode {
    if !error.use_stderr() {
        // Printing can only fail when stdout is gone; nothing left to tell.
        let _ = error.print();
        return ExitCode::SUCCESS;
    }
    if error.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
        // `reachpose` alone: the help is the answer (on stderr, as it asked for nothing).
        let _ = error.print();
        return ExitCode::from(BAD_INPUT);
    }
    let rendered = error.render().to_string();
    let first = rendered.split("\n\n").next().unwrap_or(&rendered);
    let hint = match error.kind() {
        ErrorKind::InvalidValue | ErrorKind::ValueValidation => "",
        _ => " (see --help)",
    };
    report(&format!("{}{hint}", single_line(first)));
    ExitCode::from(BAD_INPUT)
}
