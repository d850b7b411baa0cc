//! The `motion-design` command: a thin shell over the library.
//!
//! Exit codes: 0 a result on stdout; 1 an I/O or internal error; 2 an invalid
//! job (or command line), with the problem document on stderr.

use std::io::{IsTerminal, Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use motion_design::export::{self, Representation};
use motion_design::schema::{self, Limits};
use tracing_subscriber::EnvFilter;

/// Large blocks on huge pages: prompt stops and fewer page faults on big
/// grids (`motion_design::allocator`).
#[global_allocator]
static ALLOCATOR: motion_design::allocator::LargeOnHugePages =
    motion_design::allocator::LargeOnHugePages;

#[derive(Debug, Parser)]
#[command(
    name = "motion-design",
    version,
    about = "Energy-minimizing rigid-body motions through key poses"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once at start and matched at once: the size of `Serve`'s
// configuration costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
enum Command {
    /// Solve one job: read its JSON, print only the result (JSON, or glTF
    /// when the job's `output.format` is "gltf") to stdout.
    Solve(SolveArgs),
    /// Serve jobs over HTTP/JSON.
    Serve(motion_design::service::Config),
    /// Exit 0 when the server answers on /healthz.
    Healthcheck(motion_design::service::HealthcheckArgs),
}

#[derive(Debug, Args)]
struct SolveArgs {
    /// The job file; `-` or nothing reads standard input.
    file: Option<PathBuf>,
    /// Refuse jobs whose grid would have more nodes than this.
    #[arg(long, env = "MOTION_DESIGN_MAX_NODES", default_value_t = Limits::default().max_nodes)]
    max_nodes: usize,
    /// Refuse jobs that ask for more samples than this.
    #[arg(long, env = "MOTION_DESIGN_MAX_SAMPLES", default_value_t = Limits::default().max_samples)]
    max_samples: usize,
    /// Also draw the motion as an SVG picture into this file (the result
    /// still goes to stdout, in the job's `output.format`).
    #[arg(long, value_name = "OUT.svg")]
    plot: Option<PathBuf>,
    /// A TUM trajectory file (`timestamp tx ty tz qx qy qz qw` a line), read
    /// into the job's `key_stream.text`: each line an approximated key.
    #[arg(long, value_name = "FILE.tum")]
    key_stream: Option<PathBuf>,
    /// The weight of the stream's keys, when the job has no
    /// `key_stream.weight` of its own.
    #[arg(long, value_name = "RHO", requires = "key_stream")]
    stream_weight: Option<f64>,
}

/// Logs to stderr, filtered by `RUST_LOG` (else `default`), so that stdout
/// carries nothing but the result.
fn init_tracing(default: &str) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Solve(args) => {
            init_tracing("warn");
            solve(&args)
        }
        Command::Serve(config) => {
            motion_design::service::init_tracing(config.log_format);
            motion_design::service::run(config)
        }
        Command::Healthcheck(args) => motion_design::service::healthcheck(&args),
    }
}

fn solve(args: &SolveArgs) -> ExitCode {
    let job = match read_input(args.file.as_ref()) {
        Ok(bytes) => bytes,
        Err(error) => {
            let source = args
                .file
                .as_ref()
                .map_or("standard input".into(), |p| p.display().to_string());
            eprintln!("motion-design: cannot read {source}: {error}");
            return ExitCode::from(1);
        }
    };
    let limits = Limits {
        max_nodes: args.max_nodes,
        max_samples: args.max_samples,
    };
    let job = match &args.key_stream {
        None => Ok(job),
        Some(path) => match std::fs::read_to_string(path) {
            Ok(text) => schema::with_key_stream(&job, text, args.stream_weight),
            Err(error) => {
                eprintln!("motion-design: cannot read {}: {error}", path.display());
                return ExitCode::from(1);
            }
        },
    };
    match job.and_then(|job| answer(&job, &limits, args.plot.as_ref())) {
        Ok(result) => {
            let mut stdout = std::io::stdout().lock();
            match writeln!(stdout, "{result}").and_then(|()| stdout.flush()) {
                Ok(()) => ExitCode::SUCCESS,
                Err(error) => {
                    eprintln!("motion-design: cannot write the result: {error}");
                    ExitCode::from(1)
                }
            }
        }
        Err(problem) => {
            eprintln!("{}", problem.to_json());
            // A job's fault (400, 422) is a usage error; anything else is ours.
            if (400..500).contains(&problem.status) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

/// The answer document; with `plot`, the picture is written there first, so
/// that a run either gives everything it was asked for or fails.
fn answer(
    job: &[u8],
    limits: &Limits,
    plot: Option<&PathBuf>,
) -> Result<String, schema::ProblemDetails> {
    let Some(plot) = plot else {
        return export::solve_document(job, limits);
    };
    let (job, result) = schema::solve_job(job, limits)?;
    let answer = export::write_result(&job, &result, job.output_format().into())?;
    let picture = export::write_result(&job, &result, Representation::Svg)?;
    std::fs::write(plot, picture).map_err(|error| {
        schema::ProblemDetails::internal(format!("cannot write {}: {error}", plot.display()))
    })?;
    Ok(answer)
}

fn read_input(file: Option<&PathBuf>) -> std::io::Result<Vec<u8>> {
    match file {
        Some(path) if path.as_os_str() != "-" => std::fs::read(path),
        _ => {
            let mut bytes = Vec::new();
            std::io::stdin().lock().read_to_end(&mut bytes)?;
            Ok(bytes)
        }
    }
}
