//! The `reachpose` binary as a user runs it: arguments in, stdout/stderr/exit code out
//! (INTERFACES.md sections 2 and 3).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

use reachpose::Model;
use reachpose::paper::TARGET_SETS;
use serde_json::Value;

/// The paper's reach tolerance default, 0.01 mm.
const TOLERANCE: f64 = 1e-5;

fn reachpose(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_reachpose"))
        .args(args)
        .output()
        .expect("the reachpose binary runs")
}

fn stdout(output: &Output) -> String {
    String::from_utf8(output.stdout.clone()).expect("stdout is UTF-8")
}

fn stderr(output: &Output) -> String {
    String::from_utf8(output.stderr.clone()).expect("stderr is UTF-8")
}

/// Runs a command expected to answer (exit 0) and returns its stdout.
fn answered(args: &[&str]) -> String {
    let output = reachpose(args);
    assert_eq!(
        output.status.code(),
        Some(0),
        "reachpose {args:?} failed: {}",
        stderr(&output)
    );
    stdout(&output)
}

/// `solve --json` with these arguments, parsed.
fn solve_json(args: &[&str]) -> Value {
    let mut all = vec!["solve", "--json"];
    all.extend_from_slice(args);
    serde_json::from_str(&answered(&all)).expect("solve --json prints JSON")
}

/// Runs a command expected to be rejected as bad input: exit 2 and exactly one line on
/// stderr, starting `error:`. Returns that line.
fn rejected(args: &[&str]) -> String {
    let output = reachpose(args);
    let message = stderr(&output);
    assert_eq!(
        output.status.code(),
        Some(2),
        "reachpose {args:?} should exit 2; stderr: {message}"
    );
    assert_eq!(
        message.lines().count(),
        1,
        "reachpose {args:?} should print one line: {message:?}"
    );
    assert!(message.starts_with("error: "), "{message:?}");
    assert!(output.stdout.is_empty(), "nothing on stdout for bad input");
    message.trim_end().to_string()
}

fn q_of(solution: &Value) -> Vec<f64> {
    solution["q"]
        .as_array()
        .expect("q is an array")
        .iter()
        .map(|v| v.as_f64().expect("q holds numbers"))
        .collect()
}

fn point_of(value: &Value) -> [f64; 3] {
    let array = value.as_array().expect("a point is an array");
    assert_eq!(array.len(), 3);
    std::array::from_fn(|i| array[i].as_f64().expect("a coordinate is a number"))
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Checks a converged solution document: its fields, and that each listed hand reached
/// `target` (metres) within the tolerance, and no other effector is listed.
fn assert_converged(solution: &Value, targets: &[(&str, [f64; 3])]) {
    assert_eq!(solution["format"], "reachpose-solution/1");
    assert_eq!(solution["status"], "converged", "{solution}");
    assert_eq!(q_of(solution).len(), 30);
    assert!(solution["objective"].as_f64().is_some_and(|f| f >= 0.0));
    assert!(solution["iterations"].as_u64().is_some());
    assert!(solution["solve_time_us"].as_f64().is_some_and(|t| t > 0.0));
    assert!(
        solution.get("message").is_none(),
        "no message unless there is one"
    );
    let effectors = solution["effectors"]
        .as_object()
        .expect("effectors is a map");
    assert_eq!(effectors.len(), targets.len(), "{solution}");
    for (name, target) in targets {
        let entry = &effectors[*name];
        let reported_target = point_of(&entry["target"]);
        let reached = point_of(&entry["reached"]);
        let error = entry["error"].as_f64().expect("error is a number");
        assert!(distance(reported_target, *target) < 1e-12, "{name} target");
        assert!(error <= TOLERANCE, "{name} misses by {error}");
        assert!((distance(reached, *target) - error).abs() < 1e-12);
    }
}

/// A file under the temp dir with a name no other test (or run) uses; removed on drop.
struct TempPath(PathBuf);

impl TempPath {
    fn new(tag: &str) -> TempPath {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let unique = COUNTER.fetch_add(1, Ordering::Relaxed);
        TempPath(std::env::temp_dir().join(format!(
            "reachpose-cli-test-{}-{unique}-{tag}",
            std::process::id()
        )))
    }

    fn with_contents(tag: &str, contents: &str) -> TempPath {
        let path = TempPath::new(tag);
        std::fs::write(&path.0, contents).expect("temp file written");
        path
    }

    fn path(&self) -> &Path {
        &self.0
    }

    fn arg(&self) -> &str {
        self.0.to_str().expect("temp paths are UTF-8")
    }
}

impl Drop for TempPath {
    fn drop(&mut self) {
        // A folder too (with what a failed test left in it).
        if self.0.is_dir() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
        let _ = std::fs::remove_file(&self.0);
    }
}

const RIGHT: [f64; 3] = [-0.3, 0.1, 0.35];
const LEFT: [f64; 3] = [0.3, 0.1, 0.35];

// --------------------------------------------------------------------------------------
// model
// --------------------------------------------------------------------------------------

#[test]
fn model_json_reads_back_as_the_builtin() {
    let default = answered(&["model", "--json"]);
    assert_eq!(Model::from_json(&default), Ok(Model::default_model()));
    for name in Model::builtin_names() {
        let source = format!("builtin:{name}");
        let text = answered(&["model", "--model", &source, "--json"]);
        assert_eq!(Model::from_json(&text), Model::builtin(name), "{name}");
    }
}

#[test]
fn model_file_written_by_model_json_is_accepted_by_model() {
    let file = TempPath::with_contents("model.json", &answered(&["model", "--json"]));
    let text = answered(&["model", "--model", file.arg(), "--json"]);
    assert_eq!(Model::from_json(&text), Ok(Model::default_model()));
}

#[test]
fn model_table_lists_dofs_frames_and_effectors() {
    let text = answered(&["model"]);
    let model = Model::default_model();
    for dof in model.dofs() {
        assert!(text.contains(&dof.name), "{} missing", dof.name);
    }
    // Limits in degrees: the elbow's 145-degree upper limit.
    let elbow = text
        .lines()
        .find(|l| l.contains("right_elbow_flexion"))
        .expect("elbow row");
    assert!(elbow.contains("145.0"), "{elbow}");
    assert!(text.contains("right_palm") && text.contains("left_hand"));
}

// --------------------------------------------------------------------------------------
// solve
// --------------------------------------------------------------------------------------

#[test]
fn solve_right_hand_only() {
    let solution = solve_json(&["--right", "-0.3,0.1,0.35"]);
    assert_converged(&solution, &[("right_hand", RIGHT)]);
}

#[test]
fn solve_left_hand_only() {
    let solution = solve_json(&["--left", "0.3,0.1,0.35"]);
    assert_converged(&solution, &[("left_hand", LEFT)]);
}

#[test]
fn solve_both_hands() {
    let solution = solve_json(&["--right", "-0.3,0.1,0.35", "--left", "0.3,0.1,0.35"]);
    assert_converged(&solution, &[("right_hand", RIGHT), ("left_hand", LEFT)]);
}

#[test]
fn negative_values_work_with_and_without_equals() {
    let separate = solve_json(&["--right", "-0.3,0.1,0.35", "--left", "0.3,-0.05,0.35"]);
    let joined = solve_json(&["--right=-0.3,0.1,0.35", "--left=0.3,-0.05,0.35"]);
    assert_eq!(q_of(&separate), q_of(&joined));
    assert_converged(
        &joined,
        &[("right_hand", RIGHT), ("left_hand", [0.3, -0.05, 0.35])],
    );
}

#[test]
fn target_flag_equals_the_hand_shorthands() {
    let shorthand = solve_json(&["--right", "-0.3,0.1,0.35", "--left", "0.3,0.1,0.35"]);
    let named = solve_json(&[
        "--target",
        "right_hand=-0.3,0.1,0.35",
        "--target=left_hand=0.3,0.1,0.35",
    ]);
    assert_eq!(q_of(&shorthand), q_of(&named));
    assert_eq!(shorthand["effectors"], named["effectors"]);
}

#[test]
fn centimetres_equal_metres() {
    let set = TARGET_SETS[0];
    let cm = |p: [f64; 3]| format!("{},{},{}", p[0], p[1], p[2]);
    let in_cm = solve_json(&[
        "--unit",
        "cm",
        "--right",
        &cm(set.right_cm),
        "--left",
        &cm(set.left_cm),
    ]);
    assert_converged(
        &in_cm,
        &[("right_hand", set.right()), ("left_hand", set.left())],
    );
    // The same numbers in metres, as the paper module converts them: the same problem.
    let exact = solve_json(&["--right", &cm(set.right()), "--left", &cm(set.left())]);
    assert_eq!(q_of(&in_cm), q_of(&exact));
    // As a person would type them in metres (-0.417 is one rounding away from -41.7/100).
    let typed = solve_json(&[
        "--right",
        "-0.417,-0.043,0.387",
        "--left",
        "0.391,-0.044,0.401",
    ]);
    for (a, b) in q_of(&in_cm).iter().zip(q_of(&typed)) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn unreachable_target_is_an_answer() {
    let solution = solve_json(&["--right", "1.5,0,0"]);
    assert_eq!(solution["status"], "unreachable");
    let error = solution["effectors"]["right_hand"]["error"]
        .as_f64()
        .expect("error is a number");
    assert!(
        error > 0.5,
        "the hand cannot reach 1.5 m to the left: {error}"
    );
}

#[test]
fn solve_table_shows_status_errors_and_angles() {
    let text = answered(&["solve", "--right", "-0.3,0.1,0.35"]);
    assert!(text.contains("status      converged"), "{text}");
    assert!(text.contains("error (mm)"));
    let right = text
        .lines()
        .find(|l| l.starts_with("right_hand"))
        .expect("effector row");
    assert!(right.contains("(-0.3000, 0.1000, 0.3500)"), "{right}");
    assert!(text.contains("q (deg)") && text.contains("q30"));
}

#[test]
fn solve_without_a_target_is_bad_input() {
    assert!(rejected(&["solve"]).contains("no target"));
    assert!(rejected(&["solve", "--json", "--unit", "cm"]).contains("no target"));
}

#[test]
fn non_finite_coordinates_are_bad_input() {
    let message = rejected(&["solve", "--right", "NaN,0.1,0.3"]);
    assert!(
        message.contains("--right") && message.contains("finite"),
        "{message}"
    );
    let message = rejected(&["solve", "--left", "0.1,inf,0.3"]);
    assert!(
        message.contains("--left") && message.contains("y is not a finite"),
        "{message}"
    );
    let message = rejected(&["solve", "--target", "right_hand=0.1,0.2,-infinity"]);
    assert!(message.contains("--target"), "{message}");
}

#[test]
fn two_numbers_are_bad_input() {
    let message = rejected(&["solve", "--right", "1,2"]);
    assert!(
        message.contains("--right") && message.contains("three numbers"),
        "{message}"
    );
    let message = rejected(&["solve", "--right", "1,x,3"]);
    assert!(message.contains("not a number"), "{message}");
}

#[test]
fn unknown_effector_is_bad_input() {
    let message = rejected(&["solve", "--target", "right_foot=0.1,0.2,0.3"]);
    assert!(message.contains("\"right_foot\""), "{message}");
    assert!(message.contains("right_hand, left_hand"), "{message}");
}

#[test]
fn a_hand_targeted_twice_is_bad_input() {
    let message = rejected(&[
        "solve",
        "--right",
        "-0.3,0.1,0.35",
        "--target",
        "right_hand=-0.3,0.1,0.35",
    ]);
    assert!(message.contains("right_hand"), "{message}");
}

#[test]
fn bad_unit_and_tolerance_are_bad_input() {
    let message = rejected(&["solve", "--unit", "mm", "--right", "1,2,3"]);
    assert!(message.contains("--unit"), "{message}");
    let message = rejected(&["solve", "--tolerance", "-1", "--right", "1,2,3"]);
    assert!(message.contains("--tolerance"), "{message}");
}

#[test]
fn fewer_starts_answer_sooner_and_never_lower() {
    let solution = solve_json(&["--right", "-0.3,0.1,0.35", "--left", "0.3,0.1,0.35"]);
    let single = solve_json(&[
        "--right",
        "-0.3,0.1,0.35",
        "--left",
        "0.3,0.1,0.35",
        "--starts",
        "1",
    ]);
    assert_converged(&single, &[("right_hand", RIGHT), ("left_hand", LEFT)]);
    let objective = |s: &Value| s["objective"].as_f64().unwrap();
    let iterations = |s: &Value| s["iterations"].as_u64().unwrap();
    assert!(objective(&solution) <= objective(&single) * (1.0 + 1e-12));
    assert!(
        iterations(&single) < iterations(&solution),
        "one start: {} iterations, the default: {}",
        iterations(&single),
        iterations(&solution)
    );
}

#[test]
fn zero_starts_is_bad_input() {
    let message = rejected(&["solve", "--starts", "0", "--right", "1,2,3"]);
    assert!(message.contains("--starts"), "{message}");
}

#[test]
fn malformed_model_file_is_bad_input_naming_the_frame() {
    let mut file: Value = serde_json::from_str(&Model::default_model().to_json()).unwrap();
    file["frames"][5]["parent"] = Value::from("no_such_frame");
    let frame = file["frames"][5]["name"].as_str().unwrap().to_string();
    let model = TempPath::with_contents("bad-parent.json", &file.to_string());
    let message = rejected(&["solve", "--model", model.arg(), "--right", "-0.3,0.1,0.35"]);
    assert!(message.contains(&format!("{frame:?}")), "{message}");
    assert!(message.contains("no_such_frame"), "{message}");
    assert!(message.contains(model.arg()), "{message}");

    let truncated = TempPath::with_contents("truncated.json", "{\"format\": ");
    let message = rejected(&["model", "--model", truncated.arg()]);
    assert!(message.contains(truncated.arg()), "{message}");
}

#[test]
fn inconsistent_model_limits_are_bad_input() {
    let mut file: Value = serde_json::from_str(&Model::default_model().to_json()).unwrap();
    file["dofs"][17]["lower"] = Value::from(3.0);
    let model = TempPath::with_contents("reversed-limits.json", &file.to_string());
    let message = rejected(&["model", "--model", model.arg()]);
    assert!(message.contains("right_elbow_flexion"), "{message}");
}

#[test]
fn missing_model_file_is_bad_input() {
    let missing = TempPath::new("missing.json");
    let message = rejected(&["solve", "--model", missing.arg(), "--right", "1,2,3"]);
    assert!(message.contains(missing.arg()), "{message}");
    let message = rejected(&["model", "--model", "builtin:m99"]);
    assert!(
        message.contains("m99") && message.contains("m50"),
        "{message}"
    );
}

#[test]
fn usage_errors_exit_2() {
    // Each on one line naming what is wrong, as bad values are.
    for (args, named) in [
        (&["solve", "--no-such-flag"][..], "--no-such-flag"),
        (&["solve", "--right=1,2,3", "--right=1,2,3"], "--right"),
        (&["solve-batch"], "--input"),
        (
            &[
                "pose-scene",
                "--scene",
                "a.glb",
                "--out",
                "b.glb",
                "--seat",
                "s",
                "--seat-transform",
                "0,0,0",
            ],
            "--seat-transform",
        ),
        (&["no-such-command"], "no-such-command"),
    ] {
        let output = reachpose(args);
        assert_eq!(output.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8(output.stderr).unwrap();
        assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
        assert!(
            stderr.contains(named) && stderr.contains("--help"),
            "{stderr}"
        );
    }
    assert_eq!(reachpose(&[]).status.code(), Some(2));
    assert_eq!(reachpose(&["--help"]).status.code(), Some(0));
}

// --------------------------------------------------------------------------------------
// solve-batch
// --------------------------------------------------------------------------------------

/// Rows of a small batch: both hands, each hand alone, another dual-arm reach.
const BATCH_CSV: &str = "rx,ry,rz,lx,ly,lz
-0.3,0.1,0.35,0.3,0.1,0.35
-0.3,0.1,0.35,,,
,,,0.3,0.1,0.35
-0.25,0.2,0.3,0.25,0.0,0.4
-0.35,0.0,0.3,,,
";

/// The `solve` arguments of each row of `BATCH_CSV`.
const BATCH_ROWS: [&[&str]; 5] = [
    &["--right=-0.3,0.1,0.35", "--left=0.3,0.1,0.35"],
    &["--right=-0.3,0.1,0.35"],
    &["--left=0.3,0.1,0.35"],
    &["--right=-0.25,0.2,0.3", "--left=0.25,0.0,0.4"],
    &["--right=-0.35,0.0,0.3"],
];

fn json_lines(text: &str) -> Vec<Value> {
    text.lines()
        .map(|line| serde_json::from_str(line).expect("each line is one JSON object"))
        .collect()
}

/// Parses the summary line into (key, value) pairs, checking the exact key order.
fn summary_fields(stderr: &str) -> Vec<(String, String)> {
    let last = stderr.lines().last().expect("stderr has a summary line");
    let rest = last
        .strip_prefix("summary: ")
        .unwrap_or_else(|| panic!("last stderr line is the summary: {last:?}"));
    let fields: Vec<(String, String)> = rest
        .split(' ')
        .map(|field| {
            let (key, value) = field.split_once('=').expect("key=value");
            (key.to_string(), value.to_string())
        })
        .collect();
    let keys: Vec<&str> = fields.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        keys,
        [
            "count",
            "converged",
            "unreachable",
            "not_converged",
            "median_us",
            "p99_us",
            "throughput_per_s"
        ]
    );
    fields
}

#[test]
fn batch_answers_every_row_in_order_like_single_solves() {
    let input = TempPath::with_contents("batch.csv", BATCH_CSV);
    let output = TempPath::new("batch.jsonl");
    let run = reachpose(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        output.arg(),
        "--threads",
        "2",
    ]);
    assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    assert!(run.stdout.is_empty(), "with --output, nothing on stdout");
    let lines = json_lines(&std::fs::read_to_string(output.path()).unwrap());
    assert_eq!(lines.len(), BATCH_ROWS.len());

    for (row, (line, args)) in lines.iter().zip(BATCH_ROWS).enumerate() {
        let single = solve_json(args);
        assert_eq!(q_of(line), q_of(&single), "row {row}");
        assert_eq!(line["effectors"], single["effectors"], "row {row}");
        assert_eq!(line["status"], "converged", "row {row}");
    }
    let effectors = |row: usize| lines[row]["effectors"].as_object().unwrap().clone();
    assert!(effectors(1).contains_key("right_hand") && !effectors(1).contains_key("left_hand"));
    assert!(effectors(2).contains_key("left_hand") && !effectors(2).contains_key("right_hand"));

    let fields = summary_fields(&stderr(&run));
    let value = |key: &str| {
        fields
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.clone())
            .unwrap()
    };
    assert_eq!(value("count"), "5");
    assert_eq!(value("converged"), "5");
    assert_eq!(value("unreachable"), "0");
    assert_eq!(value("not_converged"), "0");
    for key in ["median_us", "p99_us", "throughput_per_s"] {
        let number: f64 = value(key).parse().expect("a number");
        assert!(number > 0.0, "{key}={number}");
        assert!(
            value(key)
                .split_once('.')
                .is_some_and(|(_, d)| d.len() == 1)
        );
    }
    let median: f64 = value("median_us").parse().unwrap();
    let p99: f64 = value("p99_us").parse().unwrap();
    assert!(median <= p99);
}

#[test]
fn batch_result_does_not_depend_on_threads() {
    let input = TempPath::with_contents("threads.csv", BATCH_CSV);
    let solve = |threads: &str| {
        let run = reachpose(&["solve-batch", "--input", input.arg(), "--threads", threads]);
        assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
        json_lines(&stdout(&run))
            .iter()
            .map(q_of)
            .collect::<Vec<_>>()
    };
    let one = solve("1");
    assert_eq!(one.len(), BATCH_ROWS.len());
    assert_eq!(one, solve("2"));
}

#[test]
fn batch_in_centimetres_with_whitespace_and_unreachable_rows() {
    let csv =
        " rx , ry , rz , lx , ly , lz \r\n-41.7,-4.3,38.7, 39.1 ,-4.4,40.1\r\n\r\n150,0,0,,,\r\n";
    let input = TempPath::with_contents("cm.csv", csv);
    let run = reachpose(&["solve-batch", "--input", input.arg(), "--unit", "cm"]);
    assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    let lines = json_lines(&stdout(&run));
    assert_eq!(lines.len(), 2);
    let set = TARGET_SETS[0];
    assert_converged(
        &lines[0],
        &[("right_hand", set.right()), ("left_hand", set.left())],
    );
    assert_eq!(lines[1]["status"], "unreachable");
    let fields = summary_fields(&stderr(&run));
    assert_eq!(fields[0], ("count".to_string(), "2".to_string()));
    assert_eq!(fields[2], ("unreachable".to_string(), "1".to_string()));
}

#[test]
fn bad_batch_line_is_reported_and_writes_nothing() {
    let csv = "rx,ry,rz,lx,ly,lz\n-0.3,0.1,0.35,0.3,0.1,0.35\n-0.3,0.1,0.35,0.3,0.1\n";
    let input = TempPath::with_contents("short-row.csv", csv);
    let output = TempPath::new("never-written.jsonl");
    let message = rejected(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        output.arg(),
    ]);
    assert!(message.contains("line 3"), "{message}");
    assert!(message.contains(input.arg()), "{message}");
    assert!(!output.path().exists(), "no output file for bad input");

    // An existing output is left as it was.
    std::fs::write(output.path(), "previous results\n").unwrap();
    rejected(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        output.arg(),
    ]);
    assert_eq!(
        std::fs::read_to_string(output.path()).unwrap(),
        "previous results\n"
    );
}

#[test]
fn batch_input_problems_name_the_line() {
    let cases = [
        ("rx,ry,rz\n1,2,3\n", "line 1"),
        ("rx,ry,rz,lx,ly,lz\n1,2,3,4,5,NaN\n", "line 2"),
        ("rx,ry,rz,lx,ly,lz\n1,2,3,,,\n1,2,3,4,,6\n", "line 3"),
        (
            "rx,ry,rz,lx,ly,lz\n1,2,3,,,\n,,,4,5,6\n1,2,abc,,,\n",
            "line 4",
        ),
        ("rx,ry,rz,lx,ly,lz\n,,,,,\n", "line 2"),
    ];
    for (csv, line) in cases {
        let input = TempPath::with_contents("bad.csv", csv);
        let message = rejected(&["solve-batch", "--input", input.arg()]);
        assert!(message.contains(line), "{csv:?}: {message}");
    }
    let missing = TempPath::new("missing.csv");
    let message = rejected(&["solve-batch", "--input", missing.arg()]);
    assert!(message.contains(missing.arg()), "{message}");
}

/// A quote never closed read as one field of the rest of the file ("found 1"), and a
/// cell of megabytes was quoted whole in the message.
#[test]
fn batch_input_messages_point_at_an_open_quote_and_cut_long_cells() {
    let input = TempPath::with_contents("quote.csv", "rx,ry,rz,lx,ly,lz\n\"-0.3,0.1,0.35,,,\n");
    let message = rejected(&["solve-batch", "--input", input.arg()]);
    assert!(
        message.contains("line 2") && message.contains("not closed"),
        "{message}"
    );
    for cell in ["1".repeat(100_000), "x".repeat(100_000)] {
        let csv = format!("rx,ry,rz,lx,ly,lz\n{cell},0.1,0.35,,,\n");
        let input = TempPath::with_contents("long.csv", &csv);
        let message = rejected(&["solve-batch", "--input", input.arg()]);
        assert!(message.len() < 300, "{} characters", message.len());
        assert!(message.contains("(100000 characters)"), "{message}");
    }
}

// --------------------------------------------------------------------------------------
// paper
// --------------------------------------------------------------------------------------

#[test]
fn paper_runs_all_three_sets() {
    let text = answered(&["paper"]);
    for set in TARGET_SETS {
        for mode in ["dual", "single"] {
            let row = text
                .lines()
                .find(|l| {
                    let mut cells = l.split_whitespace();
                    cells.next() == Some(&set.number.to_string()) && cells.next() == Some(mode)
                })
                .unwrap_or_else(|| panic!("no row for set {} {mode}:\n{text}", set.number));
            assert!(row.ends_with("converged"), "{row}");
            let right = format!(
                "({:.1}, {:.1}, {:.1})",
                set.right_cm[0], set.right_cm[1], set.right_cm[2]
            );
            assert!(row.contains(&right), "{row}");
        }
    }
    assert!(text.contains("150 ms in the paper") && text.contains("100 ms in the paper"));
    let shifts = text
        .lines()
        .filter(|l| l.trim_start().starts_with('q'))
        .count();
    assert_eq!(shifts, 12, "one shift row per spine DOF:\n{text}");
}

#[test]
fn exports_refuse_existing_files_without_force() {
    let glb = TempPath::with_contents("keep.glb", "precious");
    let usd = TempPath::new("out.usda");
    let args = [
        "solve",
        "--right",
        "-0.3,0.1,0.35",
        "--gltf",
        glb.arg(),
        "--usd",
        usd.arg(),
    ];
    let message = rejected(&args);
    assert!(message.contains("--force"), "{message}");
    assert_eq!(std::fs::read_to_string(glb.path()).unwrap(), "precious");
    assert!(
        !usd.path().exists(),
        "nothing written when the command is refused"
    );
    let mut forced = args.to_vec();
    forced.push("--force");
    answered(&forced);
    let written = std::fs::read(glb.path()).unwrap();
    assert_eq!(&written[..4], b"glTF");
    assert!(
        std::fs::read_to_string(usd.path())
            .unwrap()
            .starts_with("#usda 1.0")
    );
}

#[test]
fn pose_scene_names_a_missing_node() {
    let cabin = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/vehicle_interior/cabin.glb"
    );
    let out = TempPath::new("posed.glb");
    let message = rejected(&[
        "pose-scene",
        "--scene",
        cabin,
        "--out",
        out.arg(),
        "--right",
        "no_such_node",
    ]);
    assert!(message.contains("no_such_node"), "{message}");
    assert!(!out.path().exists());
    answered(&[
        "pose-scene",
        "--scene",
        cabin,
        "--out",
        out.arg(),
        "--left",
        "",
    ]);
    assert!(out.path().exists());
}

/// A model with one hand is posed by pose-scene's defaults: the other hand's default node
/// was looked up for a hand the model has not, and the run refused (found by an outside
/// review with the paper's single-arm body). Named explicitly, it is still refused.
#[test]
fn pose_scene_defaults_pose_a_one_handed_model() {
    let cabin = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/vehicle_interior/cabin.glb"
    );
    let mut file: Value = serde_json::from_str(&Model::default_model().to_json()).unwrap();
    file["end_effectors"]
        .as_array_mut()
        .unwrap()
        .retain(|e| e["name"] == "right_hand");
    let model = TempPath::with_contents("right-hand-only.json", &file.to_string());
    let out = TempPath::new("posed-one-hand.glb");
    let args = [
        "pose-scene",
        "--scene",
        cabin,
        "--out",
        out.arg(),
        "--model",
        model.arg(),
        "--json",
    ];
    let solution: Value = serde_json::from_str(&answered(&args)).unwrap();
    let effectors: Vec<&String> = solution["effectors"].as_object().unwrap().keys().collect();
    assert_eq!(effectors, ["right_hand"]);
    assert_eq!(solution["status"], "converged");
    let explicit = [&args[..7], &["--left", "target_left_hand", "--force"]].concat();
    let message = rejected(&explicit);
    assert!(
        message.contains("--left") && message.contains("left_hand"),
        "{message}"
    );
    // No hand to pose: both left free, or a model with neither hand (its only effector
    // renamed) and no node named.
    let both_free = [&args[..7], &["--right", "", "--left", "", "--force"]].concat();
    let message = rejected(&both_free);
    assert!(message.contains("--right and --left"), "{message}");
    file["end_effectors"][0]["name"] = "tool".into();
    let handless = TempPath::with_contents("tool-only.json", &file.to_string());
    let message = rejected(&[&args[..6], &[handless.arg(), "--force"]].concat());
    assert!(message.contains("neither hand"), "{message}");
}

/// An --out that appears while pose-scene runs is not replaced without --force, and is
/// with it: the scene comes through a FIFO, so the run has passed its check of --out (done
/// before the scene is read) when the file is made. The race had been open: the rename
/// replaced it (the unit tests in output_file.rs hold the renaming itself).
#[cfg(unix)]
#[test]
fn pose_scene_does_not_replace_an_out_that_appears_while_it_runs() {
    use std::io::Write;
    let cabin = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/vehicle_interior/cabin.glb"
    ))
    .unwrap();
    for force in [false, true] {
        let fifo = TempPath::new("scene.fifo");
        let made = Command::new("mkfifo").arg(fifo.arg()).status().unwrap();
        assert!(made.success());
        let out = TempPath::new("appearing.glb");
        let mut args = vec!["pose-scene", "--scene", fifo.arg(), "--out", out.arg()];
        if force {
            args.push("--force");
        }
        let child = Command::new(env!("CARGO_BIN_EXE_reachpose"))
            .args(&args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Opening the FIFO waits for the run to open it, after its check of --out.
        let mut writer = std::fs::OpenOptions::new()
            .write(true)
            .open(fifo.path())
            .unwrap();
        std::fs::write(out.path(), b"theirs").unwrap();
        writer.write_all(&cabin).unwrap();
        drop(writer);
        let output = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        if force {
            assert_eq!(output.status.code(), Some(0), "{stderr}");
            assert!(std::fs::read(out.path()).unwrap().starts_with(b"glTF"));
        } else {
            assert_eq!(output.status.code(), Some(2), "{stderr}");
            assert!(stderr.contains("exists; add --force"), "{stderr}");
            assert_eq!(std::fs::read(out.path()).unwrap(), b"theirs");
        }
    }
}

/// `--follow` says where the posture jumps, as the Blender bake does: the rows follow one
/// local optimum until it ends, and a right target on an arc over the head to behind the
/// shoulder turns the shoulder by 1.46 rad between two of 60 rows. One line on stderr
/// before the summary, which stays the last.
#[test]
fn batch_follow_reports_where_the_posture_jumps() {
    let mut csv = String::from("rx,ry,rz,lx,ly,lz\n");
    for k in 0..60 {
        let a = (-30.0 + 200.0 * f64::from(k) / 59.0_f64).to_radians();
        let (y, z) = (0.5 + 0.6 * a.sin(), 0.6 * a.cos());
        csv += &format!("-0.25,{y},{z},0.391,-0.044,0.401\n");
    }
    let input = TempPath::with_contents("arc.csv", &csv);
    let run = reachpose(&["solve-batch", "--input", input.arg(), "--follow"]);
    assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    let err = stderr(&run);
    let lines: Vec<&str> = err.lines().collect();
    assert!(
        lines[lines.len() - 1].starts_with("summary: count=60 "),
        "{err}"
    );
    // Row 43 of the arc is line 44 of the file (after the header).
    let warning = lines[lines.len() - 2];
    assert!(
        warning.starts_with("warning: --follow: the posture jumps")
            && warning.contains("on 1 row, first on line 44")
            && warning.contains("1.46 rad (right_shoulder_flexion on line 44)"),
        "{err}"
    );
}

#[test]
fn batch_follow_solves_each_row_from_the_answer_before() {
    // The right hand moving 1 cm a row from the paper's set 1, the left one still.
    let set = TARGET_SETS[0];
    let rows: Vec<([f64; 3], [f64; 3])> = (0..30)
        .map(|k| {
            let mut right = set.right();
            right[1] += 0.01 * k as f64;
            (right, set.left())
        })
        .collect();
    let mut csv = String::from("rx,ry,rz,lx,ly,lz\n");
    for (r, l) in &rows {
        csv += &format!("{},{},{},{},{},{}\n", r[0], r[1], r[2], l[0], l[1], l[2]);
    }
    let input = TempPath::with_contents("path.csv", &csv);
    let run = reachpose(&["solve-batch", "--input", input.arg(), "--follow"]);
    assert_eq!(run.status.code(), Some(0), "{}", stderr(&run));
    let lines = json_lines(&stdout(&run));
    assert_eq!(lines.len(), rows.len());
    assert_eq!(summary_fields(&stderr(&run))[1].1, rows.len().to_string());
    assert!(!stderr(&run).contains("jumps"), "{}", stderr(&run));

    // The engine's Solver::follow on the same rows, in process.
    let model = Model::default_model();
    let right = model.effector_index("right_hand").unwrap();
    let left = model.effector_index("left_hand").unwrap();
    let problems: Vec<reachpose::Problem> = rows
        .iter()
        .map(|(r, l)| {
            reachpose::Problem::new()
                .with_target(right, *r)
                .with_target(left, *l)
        })
        .collect();
    let mut solver = reachpose::Solver::new(&model);
    let options = reachpose::SolveOptions::default();
    for (k, (line, answer)) in lines
        .iter()
        .zip(solver.follow(&problems, &options))
        .enumerate()
    {
        assert_eq!(q_of(line), answer.unwrap().q, "row {k}");
        assert_eq!(line["status"], "converged", "row {k}");
    }
    // Without --follow the later rows are solved cold: other answers.
    let cold = json_lines(&answered(&["solve-batch", "--input", input.arg()]));
    assert_eq!(q_of(&cold[0]), q_of(&lines[0]));
    assert!((1..rows.len()).any(|k| q_of(&cold[k]) != q_of(&lines[k])));
}

#[test]
fn batch_follow_runs_on_one_thread() {
    let input = TempPath::with_contents("follow.csv", BATCH_CSV);
    let run = reachpose(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--follow",
        "--threads",
        "2",
    ]);
    assert_eq!(run.status.code(), Some(2));
    let message = stderr(&run);
    assert!(
        message.contains("--follow") && message.contains("--threads"),
        "{message}"
    );
    // One thread is what --follow runs on anyway (as Python's follow=True, threads=1).
    let one = answered(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--follow",
        "--threads",
        "1",
    ]);
    let alone = answered(&["solve-batch", "--input", input.arg(), "--follow"]);
    assert_eq!(q_lines(&one), q_lines(&alone));
}

/// The q arrays of JSON Lines output, line by line.
fn q_lines(output: &str) -> Vec<Vec<f64>> {
    output
        .lines()
        .map(|line| q_of(&serde_json::from_str(line).unwrap()))
        .collect()
}

#[test]
fn two_outputs_on_one_path_are_bad_input() {
    // A name of neither format's extension (a .glb is refused for --usd by its name).
    let shared = TempPath::new("shared.out");
    let message = rejected(&[
        "solve",
        "--right=-0.3,0.1,0.35",
        "--gltf",
        shared.arg(),
        "--usd",
        shared.arg(),
    ]);
    assert!(
        message.contains("--usd") && message.contains("--gltf"),
        "{message}"
    );
    assert!(!shared.path().exists(), "nothing written");

    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    let output = TempPath::with_contents("out.jsonl", "kept\n");
    let message = rejected(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        output.arg(),
        "--gltf",
        output.arg(),
        "--force",
    ]);
    assert!(message.contains("--output"), "{message}");
    assert_eq!(std::fs::read_to_string(output.path()).unwrap(), "kept\n");
}

#[test]
fn paper_out_on_a_file_is_bad_input_before_any_output() {
    let file = TempPath::with_contents("not-a-directory", "kept\n");
    let message = rejected(&["paper", "--out", file.arg()]);
    assert!(message.contains("not a directory"), "{message}");
    assert_eq!(std::fs::read_to_string(file.path()).unwrap(), "kept\n");
}

#[test]
fn a_model_whose_names_would_clash_in_an_export_is_bad_input() {
    let clashing = answered(&["model", "--json"]).replace("\"right_palm\"", "\"right_hand_end\"");
    let model = TempPath::with_contents("clash.json", &clashing);
    let out = TempPath::new("clash.glb");
    let args = ["solve", "--model", model.arg(), "--right=-0.3,0.1,0.35"];
    let message = rejected(&[&args[..], &["--gltf", out.arg()]].concat());
    assert!(message.contains("right_hand_end"), "{message}");
    assert!(!out.path().exists());
    // Without an export the model solves.
    assert!(answered(&args).contains("converged"));
}

#[test]
fn an_export_name_of_another_format_is_bad_input() {
    for (flag, name) in [
        ("--usd", "pose.usdc"),
        ("--gltf", "pose.gltf"),
        ("--usd", "pose.glb"),
        ("--gltf", "pose.usda"),
    ] {
        let out = TempPath::new(name);
        let message = rejected(&["solve", "--right=-0.3,0.1,0.35", flag, out.arg()]);
        assert!(
            message.contains(flag) && message.contains("name the file"),
            "{message}"
        );
        assert!(!out.path().exists());
    }
}

// --------------------------------------------------------------------------------------
// Found by an outside audit
// --------------------------------------------------------------------------------------

/// A row the core refuses (a target beyond 1e6 m) was found only when its chunk was
/// solved: the rows before it were already solved and printed. The whole input is
/// validated before anything is solved or written.
#[test]
fn a_batch_row_the_solver_refuses_is_bad_input_before_any_row_is_answered() {
    let csv = "rx,ry,rz,lx,ly,lz\n-0.3,0.1,0.35,,,\n-0.3,0.2,0.35,,,\n1e7,0,0,,,\n";
    let input = TempPath::with_contents("far-row.csv", csv);
    for follow in [false, true] {
        let mut args = vec!["solve-batch", "--input", input.arg()];
        if follow {
            args.push("--follow");
        }
        // `rejected` also checks that nothing reached stdout.
        let message = rejected(&args);
        assert!(
            message.contains("line 4") && message.contains("1e7"),
            "{message}"
        );
    }
}

/// An output in a directory that does not exist was found only when written: after the
/// solve, after the other outputs (the --output lines, the --gltf before a --usd, the
/// paper's table) were already written or printed.
#[test]
fn an_output_that_cannot_be_written_is_bad_input_before_anything_is_written() {
    let missing = TempPath::new("no-such-directory");
    let in_missing = |name: &str| missing.path().join(name).to_str().unwrap().to_string();
    let glb = TempPath::new("written-first.glb");
    let (usd, glb_in_missing) = (in_missing("pose.usda"), in_missing("pose.glb"));
    let message = rejected(&[
        "solve",
        "--right=-0.3,0.1,0.35",
        "--gltf",
        glb.arg(),
        "--usd",
        &usd,
    ]);
    assert!(
        message.contains("--usd") && message.contains(&usd),
        "{message}"
    );
    assert!(!glb.path().exists(), "the --gltf file was written");

    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    let lines = TempPath::new("written-first.jsonl");
    let message = rejected(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        lines.arg(),
        "--gltf",
        &glb_in_missing,
    ]);
    assert!(message.contains("--gltf"), "{message}");
    assert!(!lines.path().exists(), "the --output file was written");

    // A directory that cannot be made (under a file): before the table is printed.
    let file = TempPath::with_contents("a-file", "kept\n");
    let under_file = file.path().join("out");
    let message = rejected(&["paper", "--out", under_file.to_str().unwrap()]);
    assert!(message.contains("--out"), "{message}");
}

/// --output and --force replaced whatever the path named by a renamed temporary file: a
/// symbolic link to /dev/null became a regular file (run as root on /dev/null itself,
/// the device was replaced). A path that is not a regular file is written into.
#[cfg(unix)]
#[test]
fn an_output_that_is_not_a_regular_file_is_written_into_not_replaced() {
    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    for (flag, name, extra) in [
        ("--output", "null.jsonl", &[][..]),
        ("--gltf", "null.glb", &["--force"][..]),
        ("--usd", "null.usda", &["--force"][..]),
    ] {
        let link = TempPath::new(name);
        std::os::unix::fs::symlink("/dev/null", link.path()).unwrap();
        let mut args = vec!["solve-batch", "--input", input.arg(), flag, link.arg()];
        args.extend_from_slice(extra);
        answered(&args);
        let kind = std::fs::symlink_metadata(link.path()).unwrap().file_type();
        assert!(kind.is_symlink(), "{flag}: the link was replaced by a file");
    }
}

/// `solve-batch --output` naming the --input file overwrote the rows with the answers.
#[test]
fn a_batch_output_on_its_input_is_bad_input() {
    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    for args in [
        &["--output", input.arg()][..],
        &["--gltf", input.arg(), "--force"][..],
    ] {
        let message = rejected(&[&["solve-batch", "--input", input.arg()][..], args].concat());
        assert!(message.contains("--input"), "{message}");
        assert_eq!(std::fs::read_to_string(input.path()).unwrap(), BATCH_CSV);
    }
}

/// Posing into a scene posed before gave every joint name twice (the first node of each
/// name being the old human's); it is bad input before the solve, as is a scene whose
/// nodes form a cycle (which hung the command).
#[test]
fn pose_scene_refuses_a_scene_with_the_humans_names_or_a_cycle() {
    let cabin = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/vehicle_interior/cabin.glb"
    );
    let posed = TempPath::new("posed-once.glb");
    answered(&["pose-scene", "--scene", cabin, "--out", posed.arg()]);
    let twice = TempPath::new("posed-twice.glb");
    let message = rejected(&["pose-scene", "--scene", posed.arg(), "--out", twice.arg()]);
    assert!(message.contains("already has a node"), "{message}");
    assert!(!twice.path().exists());

    // Nor is the scene itself replaced, --force or not.
    let before = std::fs::read(posed.path()).unwrap();
    let message = rejected(&[
        "pose-scene",
        "--scene",
        posed.arg(),
        "--out",
        posed.arg(),
        "--force",
    ]);
    assert!(message.contains("is the --scene file"), "{message}");
    assert_eq!(std::fs::read(posed.path()).unwrap(), before);

    let json = r#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"name":"seat","children":[1]},{"name":"target_right_hand","children":[0]},{"name":"target_left_hand"}]}"#;
    let json = format!("{json:width$}", width = json.len().div_ceil(4) * 4);
    let mut cyclic = b"glTF".to_vec();
    cyclic.extend_from_slice(&2u32.to_le_bytes());
    cyclic.extend_from_slice(&(20 + json.len() as u32).to_le_bytes());
    cyclic.extend_from_slice(&(json.len() as u32).to_le_bytes());
    cyclic.extend_from_slice(b"JSON");
    cyclic.extend_from_slice(json.as_bytes());
    let scene = TempPath::new("cyclic.glb");
    std::fs::write(scene.path(), cyclic).unwrap();
    let message = rejected(&["pose-scene", "--scene", scene.arg(), "--out", twice.arg()]);
    assert!(message.contains("cycle"), "{message}");
}

/// A batch file that is not UTF-8 was refused without the line ("stream did not contain
/// valid UTF-8"); like every other problem of the input, it names the line.
#[test]
fn a_batch_file_that_is_not_utf8_names_the_line() {
    let input = TempPath::new("latin1.csv");
    std::fs::write(
        input.path(),
        b"rx,ry,rz,lx,ly,lz\n-0.3,0.1,0.35,,,\n-0.3,0.1,0.35,,,\xe9\n",
    )
    .unwrap();
    let message = rejected(&["solve-batch", "--input", input.arg()]);
    assert!(
        message.contains("line 3") && message.contains("UTF-8"),
        "{message}"
    );
}

/// A tolerance finer than doubles resolve at body scale (1e-300 m) answered reachable
/// targets `unreachable`: bad input, naming the flag.
#[test]
fn a_tolerance_below_double_precision_is_bad_input() {
    let message = rejected(&["solve", "--right=-0.3,0.1,0.35", "--tolerance", "1e-300"]);
    assert!(message.contains("--tolerance"), "{message}");
    let fine = solve_json(&["--right=-0.3,0.1,0.35", "--tolerance", "1e-12"]);
    assert_eq!(fine["status"], "converged");
    // Nor one wider than any reach: from about 1e154 m its square overflowed, and the
    // reference solver spent its whole budget (found by an outside review).
    for wide in ["1e160", "2e6"] {
        let message = rejected(&["solve", "--right=-0.3,0.1,0.35", "--tolerance", wide]);
        assert!(
            message.contains("--tolerance") && message.contains("wider than any reach"),
            "{message}"
        );
    }
    let widest = solve_json(&[
        "--right=-0.3,0.1,0.35",
        "--tolerance",
        "1e6",
        "--solver",
        "reference",
    ]);
    assert_eq!(widest["status"], "converged");
}

/// `pose-scene` and `paper` take the solver options `solve` takes (`--tolerance` and
/// `--starts` were `solve` and `solve-batch` only): a 5 cm tolerance at the cabin's
/// grips answers within it at a lower objective than the default's exact reach.
#[test]
fn every_solving_command_takes_the_solver_options() {
    let cabin = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scenes/vehicle_interior/cabin.glb"
    );
    let pose = |extra: &[&str]| -> Value {
        let out = TempPath::new("posed-options.glb");
        let mut args = vec!["pose-scene", "--scene", cabin, "--out", out.arg(), "--json"];
        args.extend_from_slice(extra);
        serde_json::from_str(&answered(&args)).expect("pose-scene --json prints JSON")
    };
    let exact = pose(&[]);
    let loose = pose(&["--tolerance", "0.05", "--starts", "2", "--solver", "fast"]);
    assert_eq!(loose["status"], "converged");
    for hand in ["right_hand", "left_hand"] {
        let error = loose["effectors"][hand]["error"].as_f64().unwrap();
        assert!(error > 0.01 && error <= 0.05, "{hand}: {error}");
    }
    let objective = |s: &Value| s["objective"].as_f64().unwrap();
    assert!(
        objective(&loose) < objective(&exact),
        "{loose} against {exact}"
    );

    // At the default tolerance the misses read 0.0050 mm; within a 5 cm zone, centimetres.
    let exact = answered(&["paper", "--starts", "1"]);
    let loose = answered(&["paper", "--tolerance", "0.05", "--starts", "1"]);
    assert!(exact.contains("R 0.0050"), "{exact}");
    assert!(
        !loose.contains("R 0.0050") && loose.contains("converged"),
        "{loose}"
    );
    let message = rejected(&["paper", "--starts", "0"]);
    assert!(message.contains("--starts"), "{message}");
}

/// The spine shift table lists the DOFs both hands' chains share, wherever the model
/// puts them (it listed DOFs 0-11, arm joints on a model whose DOFs run the other way).
#[test]
fn paper_shifts_are_the_shared_dofs_of_any_model() {
    let mut document: Value = serde_json::from_str(&Model::default_model().to_json()).unwrap();
    let n = document["dofs"].as_array().unwrap().len() as u64;
    document["dofs"].as_array_mut().unwrap().reverse();
    for frame in document["frames"].as_array_mut().unwrap() {
        if let Some(dof) = frame["dof"].as_u64() {
            frame["dof"] = Value::from(n - 1 - dof);
        }
    }
    let file = TempPath::with_contents("reversed.json", &document.to_string());
    let text = answered(&["paper", "--model", file.arg(), "--starts", "1"]);
    let shifted: Vec<&str> = text
        .lines()
        .filter(|l| l.trim_start().starts_with('q'))
        .map(|l| l.split_whitespace().nth(1).unwrap())
        .collect();
    assert_eq!(shifted.len(), 12, "{text}");
    assert!(
        shifted.iter().all(|name| name.starts_with("spine_")),
        "{text}"
    );
    assert!(
        text.contains("q30  spine_1_lateral") || text.contains("q30 spine_1_lateral"),
        "{text}"
    );
}

// --------------------------------------------------------------------------------------
// Found by a fuzz audit of the exports
// --------------------------------------------------------------------------------------

const CABIN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../scenes/vehicle_interior/cabin.glb"
);

/// The shipped cabin's JSON chunk, parsed, and its BIN chunk.
fn cabin_parts() -> (Value, Vec<u8>) {
    let glb = std::fs::read(CABIN).unwrap();
    let json_length = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let json = serde_json::from_slice(&glb[20..20 + json_length]).unwrap();
    let bin_start = 20 + json_length;
    let bin_length = u32::from_le_bytes(glb[bin_start..bin_start + 4].try_into().unwrap()) as usize;
    let bin = glb[bin_start + 8..bin_start + 8 + bin_length].to_vec();
    (json, bin)
}

/// A .glb file of `json` and, if given, a BIN chunk of `bin`.
fn glb_file(tag: &str, json: &Value, bin: Option<&[u8]>) -> TempPath {
    let mut text = json.to_string().into_bytes();
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let mut glb = b"glTF".to_vec();
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&0u32.to_le_bytes()); // the total, set below
    glb.extend_from_slice(&(text.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(&text);
    if let Some(bin) = bin {
        let mut bin = bin.to_vec();
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        glb.extend_from_slice(b"BIN\0");
        glb.extend_from_slice(&bin);
    }
    let total = glb.len() as u32;
    glb[8..12].copy_from_slice(&total.to_le_bytes());
    let file = TempPath::new(tag);
    std::fs::write(file.path(), glb).unwrap();
    file
}

/// `pose-scene` of `scene` is bad input; returns the message.
fn scene_rejected(scene: &TempPath) -> String {
    let out = TempPath::new("posed.glb");
    let message = rejected(&["pose-scene", "--scene", scene.arg(), "--out", out.arg()]);
    assert!(!out.path().exists(), "nothing written for {message}");
    message
}

/// A POSITION accessor out of range panicked inside gltf-json's validation (exit 1,
/// "index out of bounds ... mesh.rs:151"), with no accessors at all as well: bad input,
/// naming the index.
#[test]
fn a_scene_position_accessor_out_of_range_is_bad_input() {
    let (json, bin) = cabin_parts();
    let mut beyond = json.clone();
    beyond["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = Value::from(999);
    let message = scene_rejected(&glb_file("accessor-999.glb", &beyond, Some(&bin)));
    assert!(
        message.contains("meshes[0].primitives[0].attributes.POSITION is accessor 999"),
        "{message}"
    );
    let mut none = json;
    none["accessors"] = Value::Array(Vec::new());
    let message = scene_rejected(&glb_file("no-accessors.glb", &none, Some(&bin)));
    assert!(message.contains("POSITION is accessor 0"), "{message}");
    assert!(message.contains("has 0 accessors"), "{message}");
}

/// A buffer 0 longer than the BIN chunk, or without one, was accepted: the scene's
/// views then read the human's data appended there.
#[test]
fn a_scene_whose_binary_chunk_is_short_or_missing_is_bad_input() {
    let (json, bin) = cabin_parts();
    let declared = json["buffers"][0]["byteLength"].as_u64().unwrap();
    let message = scene_rejected(&glb_file("no-bin.glb", &json, None));
    assert!(
        message.contains(&format!(
            "buffer 0 declares {declared} bytes, the .glb has no BIN chunk"
        )),
        "{message}"
    );
    let message = scene_rejected(&glb_file("short-bin.glb", &json, Some(&bin[..100])));
    assert!(
        message.contains(&format!(
            "buffer 0 declares {declared} bytes, the .glb's BIN chunk has 100"
        )),
        "{message}"
    );
}

/// The JSON chunk of the .glb file at `path`, parsed.
fn glb_json(path: &Path) -> Value {
    let glb = std::fs::read(path).unwrap();
    let length = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    serde_json::from_slice(&glb[20..20 + length]).unwrap()
}

/// `--seat-transform 0,0,0,1e308,1e308,0,0` overflowed the quaternion's norm to
/// infinity: every component became 0, the targets were taken at the origin and the
/// root's rotation written was no unit quaternion. It is normalised as the half-turn
/// about (1, 1, 0) it is; a quaternion of norm below 1e-6 is refused.
#[test]
fn a_seat_transform_of_huge_components_is_normalised() {
    let huge = TempPath::new("huge-quaternion.glb");
    answered(&[
        "pose-scene",
        "--scene",
        CABIN,
        "--out",
        huge.arg(),
        "--seat-transform",
        "0,0,0,1e308,1e308,0,0",
    ]);
    let small = TempPath::new("small-quaternion.glb");
    answered(&[
        "pose-scene",
        "--scene",
        CABIN,
        "--out",
        small.arg(),
        "--seat-transform",
        "0,0,0,1,1,0,0",
    ]);
    let root_rotation = |path: &Path| -> Vec<f64> {
        let json = glb_json(path);
        let root = json["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|n| n["name"] == "reachpose_root")
            .unwrap()
            .clone();
        root["rotation"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let half = std::f64::consts::FRAC_1_SQRT_2;
    for (got, want) in root_rotation(huge.path())
        .iter()
        .zip([half, half, 0.0, 0.0])
    {
        assert!(
            (got - want).abs() < 1e-6,
            "{:?}",
            root_rotation(huge.path())
        );
    }
    assert_eq!(
        std::fs::read(huge.path()).unwrap(),
        std::fs::read(small.path()).unwrap()
    );
    let out = TempPath::new("tiny-quaternion.glb");
    let message = rejected(&[
        "pose-scene",
        "--scene",
        CABIN,
        "--out",
        out.arg(),
        "--seat-transform",
        "0,0,0,1e-7,0,0,0",
    ]);
    assert!(
        message.contains("the quaternion QX,QY,QZ,QW is zero"),
        "{message}"
    );
}

/// Two outputs on one new file through `..` or a linked folder were not seen as one
/// (`std::path::absolute` resolves neither): `solve-batch --output t/x.out --gltf
/// t/../t/x.out` exited 0 with the JSON Lines overwritten by the glTF.
#[test]
fn two_outputs_on_one_new_file_by_other_paths_are_bad_input() {
    let folder = TempPath::new("outputs");
    std::fs::create_dir(folder.path()).unwrap();
    let link = TempPath::new("outputs-link");
    std::os::unix::fs::symlink(folder.path(), link.path()).unwrap();
    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    let output = folder.path().join("x.out");
    let folder_name = folder.path().file_name().unwrap().to_str().unwrap();
    let dotted = folder.path().join("..").join(folder_name).join("x.out");
    let linked = link.path().join("x.out");
    for other in [&dotted, &linked] {
        let message = rejected(&[
            "solve-batch",
            "--input",
            input.arg(),
            "--output",
            output.to_str().unwrap(),
            "--gltf",
            other.to_str().unwrap(),
        ]);
        assert!(message.contains("is also the --output file"), "{message}");
        assert!(!output.exists(), "nothing written");
    }
    std::fs::remove_dir(folder.path()).unwrap();
}

/// `reachpose args` with stderr or stdout a socket whose reader is gone, as a closed
/// pipe is: writes fail with EPIPE.
fn with_closed(args: &[&str], stderr_closed: bool) -> Output {
    use std::os::unix::net::UnixStream;
    use std::process::Stdio;
    let (ours, theirs) = UnixStream::pair().unwrap();
    drop(ours);
    let closed = Stdio::from(std::os::fd::OwnedFd::from(theirs));
    let mut command = Command::new(env!("CARGO_BIN_EXE_reachpose"));
    command.args(args);
    if stderr_closed {
        command.stdout(Stdio::null()).stderr(closed);
    } else {
        command.stdout(closed).stderr(Stdio::piped());
    }
    command.output().unwrap()
}

/// With stderr a closed pipe, `eprintln!` panicked on EPIPE and the panic hook's own
/// `eprintln!` panicked again: SIGABRT. The exit code is the one the run earned; with
/// stdout closed the run ends quietly (exit 1: not every answer was delivered).
#[test]
fn a_closed_stderr_or_stdout_ends_the_run_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    let output = TempPath::new("out.jsonl");
    for (args, code) in [
        (vec!["solve"], 2),
        (vec!["solve", "--bogus"], 2),
        (
            vec![
                "solve-batch",
                "--input",
                input.arg(),
                "--output",
                output.arg(),
            ],
            0,
        ),
    ] {
        let status = with_closed(&args, true).status;
        assert_eq!(status.signal(), None, "{args:?}: killed by a signal");
        assert_eq!(status.code(), Some(code), "{args:?}");
    }
    let result = with_closed(&["solve", "--right=-0.3,0.1,0.35", "--json"], false);
    assert_eq!(result.status.signal(), None);
    assert_eq!(result.status.code(), Some(1));
    assert_eq!(stderr(&result), "", "quiet");
}

/// A command of several outputs wrote and renamed them one by one: one failing partway
/// (here the disk full, /dev/full) left files of this run beside those of the last.
/// Every file is written first and all are renamed at the end: nothing is replaced.
#[test]
fn a_run_failing_partway_replaces_none_of_its_outputs() {
    let glb = TempPath::new("partway.glb");
    let output = reachpose(&[
        "solve",
        "--right=-0.3,0.1,0.35",
        "--gltf",
        glb.arg(),
        "--usd",
        "/dev/full",
        "--force",
    ]);
    assert_eq!(output.status.code(), Some(1), "{}", stderr(&output));
    assert!(stderr(&output).contains("/dev/full"), "{}", stderr(&output));
    assert!(
        !glb.path().exists(),
        "the --gltf file of a failed run was written"
    );

    let input = TempPath::with_contents("rows.csv", BATCH_CSV);
    let lines = TempPath::with_contents("partway.jsonl", "kept\n");
    let output = reachpose(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        lines.arg(),
        "--gltf",
        glb.arg(),
        "--usd",
        "/dev/full",
        "--force",
    ]);
    assert_eq!(output.status.code(), Some(1), "{}", stderr(&output));
    assert_eq!(std::fs::read_to_string(lines.path()).unwrap(), "kept\n");
    assert!(!glb.path().exists());

    // paper --out: the last of its twelve files cannot be written.
    let folder = TempPath::new("paper-partway");
    std::fs::create_dir(folder.path()).unwrap();
    std::os::unix::fs::symlink("/dev/full", folder.path().join("set3_single.usda")).unwrap();
    let output = reachpose(&["paper", "--out", folder.arg(), "--force", "--starts", "1"]);
    assert_eq!(output.status.code(), Some(1), "{}", stderr(&output));
    let written: Vec<_> = std::fs::read_dir(folder.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(written, ["set3_single.usda"], "only the link is there");
    std::fs::remove_file(folder.path().join("set3_single.usda")).unwrap();
    std::fs::remove_dir(folder.path()).unwrap();
}

/// An output path that is a symbolic link: the rename replaced the link with a new file
/// and left the file it named as it was. A file replaced also lost its permissions.
#[test]
fn an_output_through_a_symbolic_link_replaces_the_file_it_names_and_keeps_its_mode() {
    use std::os::unix::fs::PermissionsExt;
    let input = TempPath::with_contents("link.csv", "rx,ry,rz,lx,ly,lz\n-0.3,0.1,0.35,,,\n");
    let real = TempPath::with_contents("real.jsonl", "previous results\n");
    std::fs::set_permissions(real.path(), std::fs::Permissions::from_mode(0o640)).unwrap();
    let link = TempPath::new("link.jsonl");
    std::os::unix::fs::symlink(real.path(), link.path()).unwrap();
    answered(&[
        "solve-batch",
        "--input",
        input.arg(),
        "--output",
        link.arg(),
    ]);
    assert!(
        std::fs::symlink_metadata(link.path())
            .unwrap()
            .file_type()
            .is_symlink(),
        "the link was replaced"
    );
    let written = std::fs::read_to_string(real.path()).unwrap();
    assert!(written.contains("\"status\":\"converged\""), "{written}");
    let mode = std::fs::metadata(real.path()).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o640);
}

const CABIN_SCENE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../scenes/vehicle_interior/cabin.glb"
);

/// pose-scene does not replace an existing --out without --force (no test had held it:
/// found by an outside mutation audit).
#[test]
fn pose_scene_refuses_an_existing_out_without_force() {
    let out = TempPath::with_contents("posed-kept.glb", "precious");
    let message = rejected(&["pose-scene", "--scene", CABIN_SCENE, "--out", out.arg()]);
    assert!(message.contains("--force"), "{message}");
    assert_eq!(std::fs::read_to_string(out.path()).unwrap(), "precious");
    answered(&[
        "pose-scene",
        "--scene",
        CABIN_SCENE,
        "--out",
        out.arg(),
        "--force",
    ]);
    assert_eq!(&std::fs::read(out.path()).unwrap()[..4], b"glTF");
}

/// paper --out on existing files is refused before anything is solved or printed (the
/// README's promise; a check moved after the solves had passed every test).
#[test]
fn paper_out_on_existing_files_is_refused_before_the_table() {
    let folder = TempPath::new("paper-existing");
    std::fs::create_dir(folder.path()).unwrap();
    std::fs::write(folder.path().join("set1_dual.glb"), "kept").unwrap();
    let message = rejected(&["paper", "--out", folder.arg(), "--starts", "1"]);
    assert!(message.contains("--force"), "{message}");
    assert_eq!(
        std::fs::read_to_string(folder.path().join("set1_dual.glb")).unwrap(),
        "kept"
    );
    std::fs::remove_file(folder.path().join("set1_dual.glb")).unwrap();
    std::fs::remove_dir(folder.path()).unwrap();
}

/// An interrupted solve-batch (SIGINT, as Ctrl-C sends; SIGTERM) removes its temporary
/// file, keeps the output it was to replace, says so, and dies by the signal (so that a
/// calling script stops too). It left the hidden temporary beside --output. A signal it
/// was started ignoring (SIGHUP under nohup) stays ignored.
#[test]
fn an_interrupted_solve_batch_leaves_no_temporary_and_the_output_as_it_was() {
    use std::os::unix::process::ExitStatusExt;
    let folder = TempPath::new("interrupted");
    std::fs::create_dir(folder.path()).unwrap();
    let input = folder.path().join("rows.csv");
    let row = "-0.417,-0.043,0.387,0.391,-0.044,0.401\n";
    std::fs::write(
        &input,
        format!("rx,ry,rz,lx,ly,lz\n{}", row.repeat(400_000)),
    )
    .unwrap();
    let output = folder.path().join("out.jsonl");
    let temporaries = || {
        std::fs::read_dir(folder.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains(".tmp")
            })
            .count()
    };
    let send = |name: &str, pid: u32| {
        let sent = Command::new("kill")
            .args([&format!("-{name}"), &pid.to_string()])
            .status();
        assert!(sent.unwrap().success());
    };
    // `trap '' HUP` starts it with SIGHUP ignored, as nohup does.
    for (signal, name, ignoring_hup) in [(2, "INT", false), (15, "TERM", false), (15, "TERM", true)]
    {
        std::fs::write(&output, "kept").unwrap();
        let command = format!(
            "{} exec '{}' solve-batch --input '{}' --output '{}' --force --threads 1",
            if ignoring_hup { "trap '' HUP;" } else { "" },
            env!("CARGO_BIN_EXE_reachpose"),
            input.display(),
            output.display()
        );
        let child = Command::new("sh")
            .args(["-c", &command])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Until its temporary file is there (the rows checked, the solving begun).
        let started = std::time::Instant::now();
        while temporaries() == 0 && started.elapsed().as_secs() < 60 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        assert_eq!(temporaries(), 1, "no temporary file appeared");
        if ignoring_hup {
            send("HUP", child.id());
            std::thread::sleep(std::time::Duration::from_millis(300));
            assert_eq!(temporaries(), 1, "an ignored SIGHUP ended the run");
        }
        send(name, child.id());
        let finished = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&finished.stderr);
        assert_eq!(
            finished.status.signal(),
            Some(signal),
            "{:?}: {stderr}",
            finished.status
        );
        assert!(
            stderr.contains("error: interrupted; the unfinished output files were removed"),
            "{stderr}"
        );
        assert_eq!(temporaries(), 0, "the temporary file was left");
        assert_eq!(std::fs::read_to_string(&output).unwrap(), "kept");
    }
}
