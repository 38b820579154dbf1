//! `reachpose.solve_batch`: many target sets, solved in parallel without the GIL.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use numpy::ndarray::Array2;
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use reachpose::{Model, Problem, Solution, SolveError, Solver, Status};

use crate::convert::{
    count, effector_index, mapping_items, point_rows, real, solve_options, units_per_metre,
};
use crate::error::{Error, Result, input_error};
use crate::model::{LEFT_HAND, PyModel, RIGHT_HAND};

/// One hand's column of targets: its effector and, per row, its target (None: free).
struct HandTargets {
    effector: usize,
    rows: Vec<Option<[f64; 3]>>,
}

/// Reads `right=` / `left=` / a `targets=` entry: shape (N, 3); a row of all NaN frees the
/// end-effector in that row, any other non-finite value is an error naming the row.
fn hand_targets(
    model: &Model,
    hand: &str,
    argument: &str,
    value: &Bound<'_, PyAny>,
    per_metre: f64,
) -> Result<HandTargets> {
    let effector = effector_index(model, hand, argument)?;
    let rows = point_rows(value, argument, per_metre)?
        .into_iter()
        .enumerate()
        .map(|(row, target)| {
            if target.iter().all(|v| v.is_nan()) {
                Ok(None)
            } else if target.iter().all(|v| v.is_finite()) {
                Ok(Some(target))
            } else {
                Err(input_error(format!(
                    "{argument}[{row}] = {target:?} has a non-finite value; a row must be all \
                     finite, or all NaN to leave {hand} free"
                )))
            }
        })
        .collect::<Result<_>>()?;
    Ok(HandTargets { effector, rows })
}

/// The problems, one per row, each solved from the neutral posture.
fn row_problems(hands: &[HandTargets], row_count: usize) -> Vec<Problem> {
    (0..row_count)
        .map(|row| {
            hands
                .iter()
                .fold(Problem::new(), |problem, hand| match hand.rows[row] {
                    Some(target) => problem.with_target(hand.effector, target),
                    None => problem,
                })
        })
        .collect()
}

/// Solves one target set per row, in parallel, with the GIL released.
///
/// right, left: shape (N, 3) targets in `unit`; a row of all NaN leaves that hand free
///     in that row; any other non-finite value is an error.
/// targets: {end-effector name: (N, 3)}, the same for any end-effector of the model (a
///     model without hands, or more than two effectors); at least one target array in
///     all, each effector once.
/// threads: worker threads (None: every core; at most four per core; pools are kept
///     between calls, and one row is solved on the calling thread). Each row is solved
///     from the neutral posture, so the answers do not depend on the thread count.
/// follow: solve the rows in order as the frames of one motion, each from the previous
///     row's answer: the postures follow one local optimum without jumping between
///     optima, several times faster, on one thread (threads must be None or 1); each
///     answer then depends on the rows before it.
/// unit, solver, tolerance, starts: as for Model.solve.
///
/// Every row is checked before any is solved: a bad one raises SolveError naming it
/// ("row 3: ..."). Ctrl-C (KeyboardInterrupt) stops the batch within a row (rows begun
/// end first).
///
/// Returns a dict of numpy arrays: q (N, dof_count), status (N,) of str, objective
/// (N,), errors (N, n_effectors) in effector order, metres, NaN for a free hand, and
/// iterations (N,).
#[pyfunction]
#[pyo3(signature = (
    model, right=None, left=None, threads=None, unit="m", solver=None, tolerance=None,
    starts=None, follow=false, targets=None
))]
#[allow(clippy::too_many_arguments)] // Python keyword arguments, one per option
pub fn solve_batch<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyModel>,
    right: Option<&Bound<'py, PyAny>>,
    left: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
    unit: &str,
    solver: Option<&str>,
    tolerance: Option<&Bound<'py, PyAny>>,
    starts: Option<&Bound<'py, PyAny>>,
    follow: bool,
    targets: Option<&Bound<'py, PyAny>>,
) -> Result<Bound<'py, PyDict>> {
    let model: &Model = &model.get().model;
    let per_metre = units_per_metre(unit)?;
    let options = solve_options(
        real(tolerance, "tolerance")?,
        solver,
        count(starts, "starts")?,
    )?;
    let threads = match count(threads, "threads")? {
        None => None,
        Some(count) if follow && count > 1 => {
            return Err(input_error(format!(
                "follow=True solves the rows in order on one thread; got threads={count}"
            )));
        }
        Some(count) if count >= 1 => Some(count as usize),
        Some(count) => {
            return Err(input_error(format!(
                "threads must be at least 1 (got {count}); None uses every core"
            )));
        }
    };

    let mut hands: Vec<(String, HandTargets)> = Vec::new();
    for (hand, argument, value) in [(RIGHT_HAND, "right", right), (LEFT_HAND, "left", left)] {
        if let Some(value) = value {
            let column = hand_targets(model, hand, argument, value, per_metre)?;
            hands.push((argument.to_string(), column));
        }
    }
    for (name, value) in mapping_items(targets, "targets")? {
        let name: String = name
            .extract()
            .map_err(|_| input_error("targets= keys must be end-effector names (str)"))?;
        let argument = format!("targets[{name:?}]");
        let column = hand_targets(model, &name, &argument, &value, per_metre)?;
        if let Some((earlier, _)) = hands.iter().find(|(_, h)| h.effector == column.effector) {
            return Err(input_error(format!(
                "{argument}: end-effector {name:?} is also given by {earlier}="
            )));
        }
        hands.push((argument, column));
    }
    let Some(row_count) = hands.first().map(|(_, hand)| hand.rows.len()) else {
        return Err(input_error(
            "solve_batch needs right=, left= or targets= (arrays of shape (N, 3))",
        ));
    };
    if let Some((argument, hand)) = hands.iter().find(|(_, h)| h.rows.len() != row_count) {
        return Err(input_error(format!(
            "every target array must have the same number of rows; {} has {row_count}, \
             {argument} has {}",
            hands[0].0,
            hand.rows.len()
        )));
    }
    let hands: Vec<HandTargets> = hands.into_iter().map(|(_, hand)| hand).collect();
    let problems = row_problems(&hands, row_count);

    // Every row is checked before any is solved: a bad row is the call's error (a
    // SolveError, as from Model.solve), found before minutes of solving, not after.
    for (row, problem) in problems.iter().enumerate() {
        reachpose::solve::check_problem(model, problem, &options).map_err(|error| {
            Error::Python(crate::error::SolveError::new_err(format!(
                "row {row}: {error}"
            )))
        })?;
    }
    // threads=N: a pool of that many kept between calls, or this thread alone for one.
    let workers = match threads {
        _ if follow => Workers::This,
        _ if row_count <= 1 => Workers::This,
        requested => match useful_threads(requested) {
            1 => Workers::This,
            useful => Workers::Pool(pool_of(useful).map_err(|error| {
                Error::Threads(format!("cannot start {useful} threads: {error}"))
            })?),
        },
    };
    // The GIL released while the rows are solved (other Python threads run meanwhile),
    // and Ctrl-C looked at every 50 ms: the batch stops within a row. Each answer goes
    // into the arrays returned as it comes (a chunk of rows at a time on a pool): holding
    // every row's Solution until the end had taken 1 KB a row.
    let mut answers = Answers::new(row_count, model.dof_count(), model.effector_count());
    match workers {
        Workers::Pool(pool) => {
            for (chunk, rows) in problems.chunks(CHUNK_ROWS).enumerate() {
                let solved = solve_on_pool(py, &pool, |stop| {
                    reachpose::solve_batch_until(model, rows, &options, stop)
                })?;
                for (offset, answer) in solved.into_iter().enumerate() {
                    answers.record(chunk * CHUNK_ROWS + offset, answer)?;
                }
            }
        }
        Workers::This => py.detach(|| {
            let mut interrupt = InterruptLook::new();
            let mut solver = Solver::new(model);
            if follow {
                for (row, answer) in solver.follow(&problems, &options).enumerate() {
                    answers.record(row, answer)?;
                    interrupt.look()?;
                }
            } else {
                for (row, problem) in problems.iter().enumerate() {
                    answers.record(row, solver.solve(problem, &options))?;
                    interrupt.look()?;
                }
            }
            Ok::<_, Error>(())
        })?,
    }
    let Answers {
        q,
        errors,
        objective,
        iterations,
        status,
    } = answers;
    let status: Vec<Py<PyAny>> = status
        .into_iter()
        .map(|status| PyString::intern(py, status.as_str()).into_any().unbind())
        .collect();

    let output = PyDict::new(py);
    output.set_item("q", PyArray2::from_owned_array(py, q))?;
    output.set_item("status", PyArray1::from_vec(py, status))?;
    output.set_item("objective", PyArray1::from_vec(py, objective))?;
    output.set_item("errors", PyArray2::from_owned_array(py, errors))?;
    output.set_item("iterations", PyArray1::from_vec(py, iterations))?;
    Ok(output)
}

/// The arrays `solve_batch` returns, filled row by row.
struct Answers {
    q: Array2<f64>,
    errors: Array2<f64>,
    objective: Vec<f64>,
    iterations: Vec<i64>,
    status: Vec<Status>,
}

impl Answers {
    fn new(rows: usize, dofs: usize, effectors: usize) -> Answers {
        Answers {
            q: Array2::zeros((rows, dofs)),
            errors: Array2::from_elem((rows, effectors), f64::NAN),
            objective: Vec::with_capacity(rows),
            iterations: Vec::with_capacity(rows),
            status: Vec::with_capacity(rows),
        }
    }

    /// Row `row`'s answer (rows come in order).
    fn record(
        &mut self,
        row: usize,
        answer: std::result::Result<Solution, SolveError>,
    ) -> Result<()> {
        // Every row was checked before any was solved, so an engine error here is
        // unexpected: say which row it came from.
        let solution = answer.map_err(|error| {
            Error::Python(crate::error::SolveError::new_err(format!(
                "row {row}: {error}"
            )))
        })?;
        for (column, value) in solution.q.iter().enumerate() {
            self.q[(row, column)] = *value;
        }
        for effector in &solution.effectors {
            self.errors[(row, effector.effector)] = effector.error;
        }
        self.objective.push(solution.objective);
        self.iterations.push(solution.iterations as i64);
        self.status.push(solution.status);
        Ok(())
    }
}

/// Rows given to a pool at a time: enough that its threads stay busy, few enough that
/// their Solutions take little memory before they go into the arrays.
const CHUNK_ROWS: usize = 4096;

/// Where a batch's rows are solved.
enum Workers {
    /// A pool of the size asked for (threads=None: every core).
    Pool(Arc<rayon::ThreadPool>),
    /// The calling thread alone (threads=1, one row, or follow=True).
    This,
}

/// How often a running batch or export looks at Ctrl-C.
const INTERRUPT_LOOK: Duration = Duration::from_millis(50);

/// Looks at Ctrl-C (Python's signal handlers) from a thread that released the GIL, at
/// most every [`INTERRUPT_LOOK`]: taking the GIL back costs little, but not every row.
pub(crate) struct InterruptLook {
    last: Instant,
}

impl InterruptLook {
    pub(crate) fn new() -> InterruptLook {
        InterruptLook {
            last: Instant::now(),
        }
    }

    pub(crate) fn look(&mut self) -> PyResult<()> {
        if self.last.elapsed() < INTERRUPT_LOOK {
            return Ok(());
        }
        self.last = Instant::now();
        Python::attach(|py| py.check_signals())
    }
}

/// The value `receiver` gets (None if its sender is gone without one), looking at Ctrl-C
/// every [`INTERRUPT_LOOK`] meanwhile (the GIL released by the caller): Err with the
/// exception a signal handler raised.
pub(crate) fn wait_looking_at_ctrl_c<T>(receiver: &mpsc::Receiver<T>) -> PyResult<Option<T>> {
    loop {
        match receiver.recv_timeout(INTERRUPT_LOOK) {
            Ok(value) => return Ok(Some(value)),
            Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(None),
            Err(mpsc::RecvTimeoutError::Timeout) => Python::attach(|py| py.check_signals())?,
        }
    }
}

/// Runs `work` on `pool` with the GIL released while this thread looks at Ctrl-C; on
/// KeyboardInterrupt (or any exception a signal handler raises) it sets the stop flag
/// `work` is given, waits for the rows begun to end, and raises it.
fn solve_on_pool<T: Send>(
    py: Python<'_>,
    pool: &rayon::ThreadPool,
    work: impl FnOnce(&AtomicBool) -> Option<T> + Send,
) -> PyResult<T> {
    let stop = AtomicBool::new(false);
    py.detach(|| {
        let (done, finished) = mpsc::channel();
        pool.in_place_scope(|scope| {
            let stop = &stop;
            scope.spawn(move |_| {
                let _ = done.send(work(stop));
            });
            match wait_looking_at_ctrl_c(&finished) {
                Ok(Some(Some(answer))) => Ok(answer),
                // Stopped only by the flag, which only this thread sets.
                Ok(Some(None) | None) => {
                    Err(PyRuntimeError::new_err("solve_batch: the workers stopped"))
                }
                Err(interrupt) => {
                    stop.store(true, Ordering::Relaxed);
                    Err(interrupt) // the scope waits for the rows begun
                }
            }
        })
    })
}

/// A pool of `threads` threads, kept between calls (a few sizes): building one each call
/// took about 0.7 ms, ten times a one-row solve. The pools are of this process: a child
/// forked after a batch has none of their threads, so it builds its own (rayon's global
/// pool, used before for threads=None, left such a child waiting for ever).
fn pool_of(
    threads: usize,
) -> std::result::Result<Arc<rayon::ThreadPool>, rayon::ThreadPoolBuildError> {
    struct Pools {
        process: u32,
        by_size: Vec<(usize, Arc<rayon::ThreadPool>)>,
    }
    static POOLS: Mutex<Pools> = Mutex::new(Pools {
        process: 0,
        by_size: Vec::new(),
    });
    let mut pools = POOLS
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let process = std::process::id();
    if pools.process != process {
        // Forked: the parent's pools' threads are not in this process. Dropping a pool
        // would signal them, so they are let go of untouched.
        std::mem::forget(std::mem::take(&mut pools.by_size));
        pools.process = process;
    }
    if let Some((_, pool)) = pools.by_size.iter().find(|(size, _)| *size == threads) {
        return Ok(Arc::clone(pool));
    }
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?,
    );
    if pools.by_size.len() >= 4 {
        pools.by_size.remove(0); // its threads end once no batch holds it
    }
    pools.by_size.push((threads, Arc::clone(&pool)));
    Ok(pool)
}

/// Threads for a batch: `requested` (None: every core), at most four per core (more
/// would only wait: a pool of many thousands of idle threads starves the machine). Not
/// fewer for fewer rows: the idle ones cost nothing, and a pool per row count was built
/// anew (0.7 ms) by batches of varying sizes.
fn useful_threads(requested: Option<usize>) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    requested.unwrap_or(cores).min(4 * cores)
}
