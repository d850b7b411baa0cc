//! The README's commands as a newcomer runs them on a fresh clone (issue 14,
//! points 1-3): its fenced `sh` blocks are parsed as shell, apart from the
//! prose, and checked for what makes a command fail when typed as written;
//! `examples/send.sh` is run for real against the server on a loopback port.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use motion_design::schema::{Limits, solve_job};
use motion_design::service::{self, Config};
use serde_json::Value;
use tokio::sync::oneshot;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn readme() -> String {
    std::fs::read_to_string(root().join("README.md")).expect("README.md")
}

/// A fenced `sh` block: the `##`/`###` heading it stands under, and its
/// commands as logical lines (continuations joined, comments dropped).
struct Block {
    section: String,
    lines: Vec<String>,
}

fn sh_blocks(markdown: &str) -> Vec<Block> {
    let mut blocks = Vec::new();
    let mut section = String::new();
    // Inside a fence: whether it is a shell block, and its lines so far.
    let mut fence: Option<(bool, Vec<String>)> = None;
    for line in markdown.lines() {
        let is_fence = line.trim_start().starts_with("```");
        match fence.take() {
            Some((true, raw)) if is_fence => blocks.push(Block {
                section: section.clone(),
                lines: logical_lines(&raw),
            }),
            Some((false, _)) if is_fence => {}
            Some((sh, mut raw)) => {
                raw.push(line.to_owned());
                fence = Some((sh, raw));
            }
            None if is_fence => {
                let language = line.trim_start().trim_start_matches('`').trim();
                fence = Some((language == "sh", Vec::new()));
            }
            None if line.starts_with('#') => {
                line.trim_start_matches('#').trim().clone_into(&mut section);
            }
            None => {}
        }
    }
    assert!(fence.is_none(), "README.md ends inside a code block");
    blocks
}

/// Joins `\`-continued lines and lines ending in a pipe, drops comments.
fn logical_lines(raw: &[String]) -> Vec<String> {
    let mut lines = Vec::new();
    let mut pending = String::new();
    for line in raw {
        let code = strip_comment(line);
        let code = code.trim_end();
        if let Some(head) = code.strip_suffix('\\') {
            pending.push_str(head);
            pending.push(' ');
        } else if code.ends_with('|') || code.ends_with("&&") {
            pending.push_str(code);
            pending.push(' ');
        } else {
            pending.push_str(code);
            if !pending.trim().is_empty() {
                lines.push(pending.trim().to_owned());
            }
            pending.clear();
        }
    }
    assert!(
        pending.trim().is_empty(),
        "a block ends in a continuation: {pending}"
    );
    lines
}

/// The line up to an unquoted `#` that starts a word.
fn strip_comment(line: &str) -> String {
    let (mut single, mut double) = (false, false);
    let mut previous = ' ';
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && previous.is_whitespace() => return line[..i].to_owned(),
            _ => {}
        }
        previous = c;
    }
    line.to_owned()
}

/// The simple commands of a logical line, each as its words (quotes kept
/// inside words): split at unquoted `|`, `&`, `;`, `(`, `)` and `$(`.
fn simple_commands(line: &str) -> Vec<Vec<String>> {
    let mut commands = Vec::new();
    let mut words: Vec<String> = Vec::new();
    let mut word = String::new();
    let (mut single, mut double) = (false, false);
    let end_word = |word: &mut String, words: &mut Vec<String>| {
        if !word.is_empty() {
            words.push(std::mem::take(word));
        }
    };
    for c in line.chars() {
        match c {
            '\'' if !double => {
                single = !single;
                word.push(c);
            }
            '"' if !single => {
                double = !double;
                word.push(c);
            }
            '|' | '&' | ';' | '(' | ')' if !single && !double => {
                if c == '(' && word.ends_with('$') {
                    word.pop();
                }
                end_word(&mut word, &mut words);
                if !words.is_empty() {
                    commands.push(std::mem::take(&mut words));
                }
            }
            c if c.is_whitespace() && !single && !double => end_word(&mut word, &mut words),
            c => word.push(c),
        }
    }
    end_word(&mut word, &mut words);
    if !words.is_empty() {
        commands.push(words);
    }
    commands
}

const KEYWORDS: [&str; 8] = ["until", "while", "do", "done", "then", "if", "fi", "!"];

/// A command's program and the variables it assigns, skipping shell
/// keywords and leading `NAME=value` words.
fn program_of(words: &[String]) -> (Option<&str>, Vec<String>) {
    let mut assigned = Vec::new();
    for word in words {
        if KEYWORDS.contains(&word.as_str()) {
            continue;
        }
        match assignment(word) {
            Some(name) => assigned.push(name),
            None => return (Some(word), assigned),
        }
    }
    (None, assigned)
}

fn assignment(word: &str) -> Option<String> {
    let (name, _) = word.split_once('=')?;
    let mut chars = name.chars();
    let first = chars.next()?;
    ((first.is_ascii_alphabetic() || first == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_'))
    .then(|| name.to_owned())
}

/// The `$NAME` and `${NAME...}` expansions outside single quotes.
fn variables_used(line: &str) -> Vec<String> {
    let mut used = Vec::new();
    let (mut single, mut double) = (false, false);
    let chars: Vec<char> = line.chars().collect();
    for (i, &c) in chars.iter().enumerate() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '$' if !single => {
                let rest = chars[i + 1..].iter().skip_while(|&&c| c == '{');
                let name: String = rest
                    .take_while(|c| c.is_ascii_alphanumeric() || **c == '_')
                    .collect();
                if name.chars().next().is_some_and(|c| !c.is_ascii_digit()) {
                    used.push(name);
                }
            }
            _ => {}
        }
    }
    used
}

/// The environment variables the README names (in backticks, upper case).
fn documented_variables(markdown: &str) -> BTreeSet<String> {
    markdown
        .split('`')
        .skip(1)
        .step_by(2)
        .flat_map(|code| code.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')))
        .filter(|w| {
            w.len() > 2
                && w.contains('_')
                && w.chars()
                    .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
        })
        .map(str::to_owned)
        .collect()
}

// ------------------------------------------------------------- the parser

#[test]
fn the_parser_sees_programs_assignments_and_expansions() {
    let lines = logical_lines(&[
        "ID=$(curl -s -X POST 'http://x/#a' \\".to_owned(),
        "     --data @j | python3 -c 'print($NOT)')  # a comment with $NOR".to_owned(),
        "until motion-design healthcheck; do sleep 1; done".to_owned(),
    ]);
    assert_eq!(lines.len(), 2, "{lines:?}");
    let programs: Vec<_> = simple_commands(&lines[0])
        .iter()
        .map(|w| program_of(w).0.map(str::to_owned))
        .collect();
    assert_eq!(
        programs,
        [None, Some("curl".into()), Some("python3".into())]
    );
    assert_eq!(program_of(&simple_commands(&lines[0])[0]).1, ["ID"]);
    assert!(
        variables_used(&lines[0]).is_empty(),
        "{:?}",
        variables_used(&lines[0])
    );
    assert_eq!(
        variables_used("curl http://h/v1/jobs/$ID/plot.svg \"${X:-1}\""),
        ["ID", "X"]
    );
    let programs: Vec<_> = simple_commands(&lines[1])
        .iter()
        .filter_map(|w| program_of(w).0.map(str::to_owned))
        .collect();
    assert_eq!(programs, ["motion-design", "sleep"]);
}

// ------------------------------------------------------ the README itself

#[test]
fn the_readme_refers_to_nothing_outside_the_clone() {
    let text = readme();
    for (number, line) in text.lines().enumerate() {
        assert!(
            !line.contains("../") && !line.contains("shared/"),
            "README.md:{}: a path outside the repository: {line}",
            number + 1
        );
    }
    for block in sh_blocks(&text) {
        for line in &block.lines {
            assert!(!line.contains("../shared"), "{}: {line}", block.section);
        }
    }
    // Every relative link is a file of the repository.
    for target in text.split("](").skip(1).filter_map(|s| s.split(')').next()) {
        if !target.contains("://") && !target.starts_with('#') {
            assert!(
                root().join(target).exists(),
                "README links to missing {target}"
            );
        }
    }
    // The method is cited by its paper, authors in full.
    let head: String = text.split("\n\n").take(2).collect();
    for name in [
        "Michael Hofer",
        "Helmut Pottmann",
        "Bahram Ravani",
        "Variational",
        "2004",
    ] {
        assert!(
            head.replace('\n', " ").contains(name),
            "the citation lacks {name}"
        );
    }
}

#[test]
fn every_motion_design_command_follows_its_cargo_install() {
    let mut installed = false;
    let mut commands = 0;
    for block in sh_blocks(&readme()) {
        for line in &block.lines {
            for words in simple_commands(line) {
                let (program, _) = program_of(&words);
                if program == Some("cargo") && words.iter().any(|w| w == "install") {
                    installed |= words.windows(2).any(|w| w[0] == "--path" && w[1] == ".");
                }
                if program == Some("motion-design") {
                    commands += 1;
                    assert!(
                        installed,
                        "{}: `{line}` runs motion-design before any `cargo install --path .`",
                        block.section
                    );
                }
            }
        }
    }
    assert!(
        commands > 0,
        "no motion-design command found: the parser is wrong"
    );
}

#[test]
fn the_set_up_server_is_backgrounded_or_in_another_terminal() {
    let text = readme();
    let blocks = sh_blocks(&text);
    let set_up = blocks
        .iter()
        .find(|b| b.section == "Set-up on a fresh machine")
        .expect("a set-up block");
    let serve = set_up
        .lines
        .iter()
        .find(|l| {
            simple_commands(l)
                .iter()
                .any(|w| w.iter().any(|w| w == "serve"))
        })
        .expect("the set-up block starts the server");
    let section = text
        .split("## Set-up on a fresh machine")
        .nth(1)
        .and_then(|s| s.split("\n## ").next())
        .unwrap_or_default();
    let prose_says = section.replace('\n', " ").contains("another terminal");
    let backgrounded = serve.ends_with('&') && !serve.ends_with("&&");
    assert!(
        backgrounded || prose_says,
        "`{serve}` never returns, and nothing says to run it elsewhere"
    );
    // Nothing after it may wait for it: the server must be the first command
    // or backgrounded, and something later stops it or the prose says how.
    if backgrounded {
        assert!(
            set_up.lines.iter().any(|l| l.starts_with("kill")) || section.contains("Ctrl-C"),
            "the backgrounded server is never stopped"
        );
    }
}

#[test]
fn every_shell_variable_is_set_in_its_block_or_documented() {
    let text = readme();
    let documented = documented_variables(&text);
    assert!(
        documented.contains("MOTION_DESIGN_LISTEN"),
        "{documented:?}"
    );
    let mut seen = 0;
    for block in sh_blocks(&text) {
        let mut assigned = BTreeSet::new();
        for line in &block.lines {
            // Uses on a line come before the line's own assignment takes effect
            // (`ID=$(... $ID ...)`), except in a later simple command of it.
            for words in simple_commands(line) {
                let command = words.join(" ");
                for name in variables_used(&command) {
                    seen += 1;
                    assert!(
                        assigned.contains(&name) || documented.contains(&name),
                        "{}: `{line}` uses ${name}, set nowhere before it in the block \
                         and not a documented environment variable",
                        block.section
                    );
                }
                assigned.extend(program_of(&words).1);
            }
        }
    }
    assert!(seen > 0, "no variable found: the parser is wrong");
}

#[test]
fn the_readme_test_command_is_the_one_ci_runs() {
    let ci = std::fs::read_to_string(root().join(".ci/run")).expect(".ci/run");
    let ci_tests: Vec<&str> = ci
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("cargo test"))
        .collect();
    assert_eq!(
        ci_tests.len(),
        1,
        ".ci/run runs one test command: {ci_tests:?}"
    );
    let blocks = sh_blocks(&readme());
    let set_up = blocks
        .iter()
        .find(|b| b.section == "Set-up on a fresh machine")
        .expect("a set-up block");
    let readme_tests: Vec<&String> = set_up
        .lines
        .iter()
        .filter(|l| l.starts_with("cargo test"))
        .collect();
    assert_eq!(
        readme_tests,
        [ci_tests[0]],
        "the README's test command is not CI's"
    );
}

// ---------------------------------------------------- examples/send.sh

/// Runs `examples/send.sh` with only the given environment variables of its
/// own (the test's MOTION_DESIGN_* are removed).
fn send(env: &[(&str, String)]) -> std::process::Output {
    let mut command = Command::new("bash");
    command.arg(root().join("examples/send.sh"));
    for (name, _) in std::env::vars() {
        if name.starts_with("MOTION_DESIGN_") {
            command.env_remove(name);
        }
    }
    for (name, value) in env {
        command.env(name, value);
    }
    command.output().expect("bash runs examples/send.sh")
}

fn examples() -> Vec<PathBuf> {
    let mut jobs: Vec<PathBuf> = std::fs::read_dir(root().join("examples"))
        .expect("examples/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    jobs.sort();
    jobs
}

/// Checks send.sh's table against the examples solved here, in-process.
fn check_table(output: &std::process::Output) {
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "send.sh failed ({}): {}\n{stdout}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let rows: Vec<Vec<&str>> = stdout
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().collect())
        .collect();
    let jobs = examples();
    assert_eq!(rows.len(), jobs.len(), "one row per example:\n{stdout}");
    for (row, job) in rows.iter().zip(&jobs) {
        let name = job.file_name().and_then(|n| n.to_str()).unwrap();
        assert_eq!(row[0], name, "{stdout}");
        let bytes = std::fs::read(job).expect("example");
        let (_, result) = solve_job(&bytes, &Limits::default()).expect("a valid example");
        let result = serde_json::to_value(&result).expect("result JSON");
        for (column, field) in [(1, "objective"), (2, "e2"), (3, "e1")] {
            let printed: f64 = row[column].parse().expect("a number");
            let solved = result["energy"][field].as_f64().expect("an energy");
            assert!(
                (printed - solved).abs() <= 1e-7 * solved.abs().max(1e-12),
                "{name} {field}: send.sh printed {printed}, the solver gives {solved}"
            );
        }
        assert_eq!(
            row[5],
            result["convergence"]["iterations"].to_string(),
            "{name}"
        );
        assert_eq!(
            Value::from(row[6]),
            result["convergence"]["reason"],
            "{name}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn send_sh_sends_every_example_to_motion_design_url() {
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(root().join("examples/send.sh"))
        .output()
        .expect("bash -n");
    assert!(
        syntax.status.success(),
        "{}",
        String::from_utf8_lossy(&syntax.stderr)
    );

    let listener = service::listen("127.0.0.1:0".parse().unwrap()).expect("bind loopback");
    let address = listener.local_addr().expect("local address");
    let (shutdown, signal) = oneshot::channel::<()>();
    let config = Config {
        workers: std::num::NonZeroUsize::new(2),
        shutdown_grace: Duration::from_millis(100),
        ..Config::default()
    };
    let server = tokio::spawn(service::serve_on(listener, config, async {
        let _ = signal.await;
    }));
    let url = format!("http://{address}");
    let port = address.port();

    let runs = [
        ("MOTION_DESIGN_URL", url.clone()),
        ("MOTION_DESIGN_LISTEN", format!("127.0.0.1:{port}")),
        ("MOTION_DESIGN_LISTEN", format!("0.0.0.0:{port}")),
    ];
    for (name, value) in runs {
        let output = tokio::task::spawn_blocking(move || send(&[(name, value)]))
            .await
            .expect("send.sh ran");
        check_table(&output);
    }
    // The answers came from this server, not from another one on the
    // default port: it finished every example, three times.
    let metrics = reqwest::get(format!("{url}/metrics"))
        .await
        .expect("metrics")
        .text()
        .await
        .expect("metrics text");
    let finished: f64 = metrics
        .lines()
        .filter(|l| l.starts_with("motion_design_jobs_finished_total"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum();
    assert!(
        finished >= (3 * examples().len()) as f64,
        "this server finished {finished} jobs:\n{metrics}"
    );

    let _ = shutdown.send(());
    server.await.expect("server task").expect("clean shutdown");
}
