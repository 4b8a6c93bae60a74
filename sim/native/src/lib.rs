//! pico_native: the compiled core of PICO-ROS (Python module built with PyO3 and maturin).
//!
//! `distance_maps(grid, goals)`, `guided_distance_maps(grid, goals, costs)`, `odrmstar(grid, starts, goals, eps, time_limit, memory_mb)`,
//! `lacam(grid, starts, goals, time_limit, seed, conflicts, memory_mb, anytime)` and
//! `observe_into(grid, pos, goals, fov, out)`; they release the GIL while they compute, so
//! Python threads run them in parallel.
//! Cells are (row, col) int64 on the Python side; grids are bool, True = obstacle.
//! Arrays cross the boundary through the buffer protocol (numpy converts them), which keeps
//! the build free of the numpy and ndarray crates.

mod colset;
mod grid;
mod lacam;
mod mstar;
mod observe;

use std::time::{Duration, Instant};

use pyo3::buffer::{Element, PyBuffer};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyTuple};

use grid::{Cell, Grid};
use mstar::{Conflicts, Fail, Problem};

/// A C-contiguous copy of `obj` converted to `dtype` (numpy.ascontiguousarray), and its shape.
fn array<T: Element + Copy>(obj: &Bound<'_, PyAny>, dtype: &str) -> PyResult<(Vec<T>, Vec<usize>)> {
    let py = obj.py();
    let arr = py.import("numpy")?.call_method1("ascontiguousarray", (obj, dtype))?;
    let buf = PyBuffer::<T>::get(&arr)?;
    Ok((buf.to_vec(py)?, buf.shape().to_vec()))
}

/// A new writable numpy array of `dtype` and `shape` holding `bytes` (native byte order).
fn numpy_array<'py>(py: Python<'py>, bytes: &[u8], dtype: &str, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let flat = py.import("numpy")?.call_method1("frombuffer", (PyByteArray::new(py, bytes), dtype))?;
    flat.call_method1("reshape", (PyTuple::new(py, shape)?,))
}

/// A grid (any shape) as bytes, 1 = obstacle: truthy = obstacle, as numpy casts to bool, then
/// viewed as bytes for the buffer protocol.
fn grid_bytes(obj: &Bound<'_, PyAny>) -> PyResult<(Vec<u8>, Vec<usize>)> {
    let as_bool = obj.py().import("numpy")?.call_method1("ascontiguousarray", (obj, "bool"))?;
    array::<u8>(&as_bool.call_method1("view", ("uint8",))?, "uint8")
}

fn to_grid(obj: &Bound<'_, PyAny>) -> PyResult<Grid> {
    let (cells, shape) = grid_bytes(obj)?;
    if shape.len() != 2 {
        return Err(PyValueError::new_err(format!("grid must be 2-D, got shape {shape:?}")));
    }
    let blocked: Vec<bool> = cells.iter().map(|&x| x != 0).collect();
    Grid::new(shape[0], shape[1], &blocked).map_err(PyValueError::new_err)
}

/// (N, 2) (row, col) cells -> cell ids, checking bounds and (with `free`) obstacles.
fn to_cells(g: &Grid, obj: &Bound<'_, PyAny>, what: &str, free: bool) -> PyResult<Vec<Cell>> {
    let (flat, shape) = array::<i64>(obj, "int64")?;
    if shape.len() != 2 || shape[1] != 2 {
        return Err(PyValueError::new_err(format!("{what} must have shape (N, 2), got {shape:?}")));
    }
    let mut out = Vec::with_capacity(shape[0]);
    for (i, rc) in flat.chunks_exact(2).enumerate() {
        let (r, c) = (rc[0], rc[1]);
        if r < 0 || c < 0 || r >= g.h as i64 || c >= g.w as i64 {
            return Err(PyValueError::new_err(format!("{what}[{i}] = ({r}, {c}) is outside the {}x{} grid", g.h, g.w)));
        }
        let cell = r as usize * g.w + c as usize;
        if free && !g.is_free(cell) {
            return Err(PyValueError::new_err(format!("{what}[{i}] = ({r}, {c}) is an obstacle")));
        }
        out.push(cell as Cell);
    }
    Ok(out)
}

/// (N, H, W) int32 BFS distance from every cell to each goal; -1 where unreachable.
#[pyfunction]
fn distance_maps<'py>(
    py: Python<'py>,
    grid: &Bound<'py, PyAny>,
    goals: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let g = to_grid(grid)?;
    let goals = to_cells(&g, goals, "goals", false)?;
    let bytes: Vec<u8> = py.detach(|| {
        goals.iter().flat_map(|&c| g.bfs(c as usize)).flat_map(|d| d.to_ne_bytes()).collect()
    });
    numpy_array(py, &bytes, "int32", &[goals.len(), g.h, g.w])
}

/// (N, H, W) int32 least cost from every cell to each goal, a move with action a into a cell y
/// costing costs[a, y] ((5, H, W) int32, >= 1 for the four moves: sim.distance.move_costs, the
/// guided distance of Settings.highways); -1 where unreachable.
#[pyfunction]
fn guided_distance_maps<'py>(
    py: Python<'py>,
    grid: &Bound<'py, PyAny>,
    goals: &Bound<'py, PyAny>,
    costs: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let g = to_grid(grid)?;
    let goals = to_cells(&g, goals, "goals", false)?;
    let (cost, shape) = array::<i32>(costs, "int32")?;
    if shape != [5, g.h, g.w] {
        return Err(PyValueError::new_err(format!("costs must have shape (5, {}, {}), got {shape:?}", g.h, g.w)));
    }
    if cost[g.cells()..].iter().any(|&c| c < 1) {
        return Err(PyValueError::new_err("costs of the four moves must be >= 1"));
    }
    let bytes: Vec<u8> = py.detach(|| {
        goals.iter().flat_map(|&c| g.guided(c as usize, &cost)).flat_map(|d| d.to_ne_bytes()).collect()
    });
    numpy_array(py, &bytes, "int32", &[goals.len(), g.h, g.w])
}

/// Plans collision-free joint paths with ODrM*. `conflicts` is "primal" (vertex and swap
/// conflicts), "no_rotation" (also rotations of 3+ agents) or "id_order" (also following a
/// higher-id agent: each step runs as planned under the id-order rules); see mstar::Conflicts.
///
/// Returns (status, paths, expanded, peak_bytes): status is "solved", "timeout",
/// "out_of_memory" or "no_solution"; paths is (N, T+1, 2) int64 (row, col) when solved, else
/// None.
#[pyfunction]
#[pyo3(signature = (grid, starts, goals, eps=2.0, time_limit=12.0, memory_mb=2048.0, conflicts="primal"))]
fn odrmstar<'py>(
    py: Python<'py>,
    grid: &Bound<'py, PyAny>,
    starts: &Bound<'py, PyAny>,
    goals: &Bound<'py, PyAny>,
    eps: f64,
    time_limit: f64,
    memory_mb: f64,
    conflicts: &str,
) -> PyResult<(String, Option<Bound<'py, PyAny>>, u64, usize)> {
    if !(eps >= 1.0 && eps.is_finite()) {
        return Err(PyValueError::new_err(format!("eps must be a finite number >= 1, got {eps}")));
    }
    if !(time_limit > 0.0 && time_limit.is_finite()) {
        return Err(PyValueError::new_err(format!("time_limit must be positive, got {time_limit}")));
    }
    if !(memory_mb > 0.0 && memory_mb.is_finite()) {
        return Err(PyValueError::new_err(format!("memory_mb must be positive, got {memory_mb}")));
    }
    let start_clock = Instant::now();
    let conflicts = parse_conflicts(conflicts)?;
    let g = to_grid(grid)?;
    let (starts, goals) = to_agents(&g, starts, goals)?;
    let w = g.w;
    let n = starts.len();
    let outcome = py.detach(|| {
        let dist: Vec<Vec<i32>> = goals.iter().map(|&c| g.bfs(c as usize)).collect();
        let policy = dist.iter().map(|d| g.policy(d)).collect();
        let prob = Problem { grid: &g, conflicts, goals: goals.clone(), dist, policy };
        let deadline = start_clock + Duration::from_secs_f64(time_limit);
        mstar::plan(&prob, &starts, eps, deadline, (memory_mb * 1024.0 * 1024.0) as usize)
    });
    let (status, paths) = match outcome.result {
        Ok(joint) => ("solved", Some(joint_paths(py, &joint, n, w)?)),
        Err(Fail::Timeout) => ("timeout", None),
        Err(Fail::OutOfMemory) => ("out_of_memory", None),
        Err(Fail::NoSolution) => ("no_solution", None),
    };
    Ok((status.to_string(), paths, outcome.expanded, outcome.peak_bytes))
}

/// Starts and goals: (N, 2) free cells each, as many starts as goals, no cell shared.
fn to_agents(g: &Grid, starts: &Bound<'_, PyAny>, goals: &Bound<'_, PyAny>) -> PyResult<(Vec<Cell>, Vec<Cell>)> {
    let starts = to_cells(g, starts, "starts", true)?;
    let goals = to_cells(g, goals, "goals", true)?;
    if starts.len() != goals.len() {
        return Err(PyValueError::new_err(format!("{} starts but {} goals", starts.len(), goals.len())));
    }
    for (what, cells) in [("starts", &starts), ("goals", &goals)] {
        let mut seen = std::collections::HashSet::new();
        for (i, c) in cells.iter().enumerate() {
            if !seen.insert(*c) {
                return Err(PyValueError::new_err(format!(
                    "{what}[{i}] = ({}, {}) is shared with an earlier agent",
                    *c as usize / g.w,
                    *c as usize % g.w
                )));
            }
        }
    }
    Ok((starts, goals))
}

/// One configuration per step -> (N, T+1, 2) int64 (row, col) numpy array.
fn joint_paths<'py>(py: Python<'py>, joint: &[Vec<Cell>], n: usize, w: usize) -> PyResult<Bound<'py, PyAny>> {
    let t = joint.len();
    let mut flat = vec![0i64; n * t * 2];
    for (s, coord) in joint.iter().enumerate() {
        for (a, &c) in coord.iter().enumerate() {
            flat[(a * t + s) * 2] = (c as usize / w) as i64;
            flat[(a * t + s) * 2 + 1] = (c as usize % w) as i64;
        }
    }
    let bytes: Vec<u8> = flat.iter().flat_map(|x| x.to_ne_bytes()).collect();
    numpy_array(py, &bytes, "int64", &[n, t, 2])
}

fn parse_conflicts(conflicts: &str) -> PyResult<Conflicts> {
    match conflicts {
        "primal" => Ok(Conflicts::Primal),
        "no_rotation" => Ok(Conflicts::NoRotation),
        "id_order" => Ok(Conflicts::IdOrder),
        other => Err(PyValueError::new_err(format!(
            "conflicts must be 'primal', 'no_rotation' or 'id_order', got {other:?}"
        ))),
    }
}

/// Plans collision-free joint paths with LaCAM* (PIBT as its configuration generator; see
/// lacam.rs). `conflicts` as for odrmstar; "id_order" plans run step for step under the
/// id-order "pico" rules. Deterministic for a given `seed` unless the time limit cuts it.
/// With `anytime` the search refines the first plan until `time_limit` (LaCAM*).
///
/// Returns (status, paths, nodes, peak_bytes): status is "solved", "timeout",
/// "out_of_memory" or "no_solution" (proved: every reachable configuration was tried);
/// paths is (N, T+1, 2) int64 (row, col) when solved, else None; nodes counts the distinct
/// configurations reached.
#[pyfunction]
#[pyo3(signature = (grid, starts, goals, time_limit=10.0, seed=0, conflicts="id_order", memory_mb=2048.0, anytime=false))]
#[pyo3(name = "lacam")]
#[allow(clippy::too_many_arguments)]
fn py_lacam<'py>(
    py: Python<'py>,
    grid: &Bound<'py, PyAny>,
    starts: &Bound<'py, PyAny>,
    goals: &Bound<'py, PyAny>,
    time_limit: f64,
    seed: u64,
    conflicts: &str,
    memory_mb: f64,
    anytime: bool,
) -> PyResult<(String, Option<Bound<'py, PyAny>>, u64, usize)> {
    if !(time_limit > 0.0 && time_limit.is_finite()) {
        return Err(PyValueError::new_err(format!("time_limit must be positive, got {time_limit}")));
    }
    if !(memory_mb > 0.0 && memory_mb.is_finite()) {
        return Err(PyValueError::new_err(format!("memory_mb must be positive, got {memory_mb}")));
    }
    let start_clock = Instant::now();
    let conflicts = parse_conflicts(conflicts)?;
    let g = to_grid(grid)?;
    let (starts, goals) = to_agents(&g, starts, goals)?;
    let (n, w) = (starts.len(), g.w);
    let outcome = py.detach(|| {
        let dist: Vec<Vec<i32>> = goals.iter().map(|&c| g.bfs(c as usize)).collect();
        let opt = lacam::Options {
            conflicts,
            seed,
            deadline: start_clock + Duration::from_secs_f64(time_limit),
            mem_cap: (memory_mb * 1024.0 * 1024.0) as usize,
            anytime,
        };
        lacam::plan(&g, &starts, &goals, &dist, &opt)
    });
    let (status, paths) = match outcome.result {
        Ok(joint) => ("solved", Some(joint_paths(py, &joint, n, w)?)),
        Err(Fail::Timeout) => ("timeout", None),
        Err(Fail::OutOfMemory) => ("out_of_memory", None),
        Err(Fail::NoSolution) => ("no_solution", None),
    };
    Ok((status.to_string(), paths, outcome.nodes, outcome.peak_bytes))
}

/// PICO's observation channels of a batch (sim/observe.py): grid (B, H, W) bool, pos / goals
/// (B, N, 2) int64 cells inside the grid, `out` a C-contiguous, writable, zero-filled float32
/// array of shape (B, N, 4, fov, fov), written in place (only its ones).
#[pyfunction]
fn observe_into<'py>(
    py: Python<'py>,
    grid: &Bound<'py, PyAny>,
    pos: &Bound<'py, PyAny>,
    goals: &Bound<'py, PyAny>,
    fov: usize,
    out: &Bound<'py, PyAny>,
) -> PyResult<()> {
    let (g, gshape) = grid_bytes(grid)?;
    let (p, pshape) = array::<i64>(pos, "int64")?;
    let (q, qshape) = array::<i64>(goals, "int64")?;
    if gshape.len() != 3 || pshape.len() != 3 || pshape[2] != 2 || qshape != pshape || pshape[0] != gshape[0] {
        return Err(PyValueError::new_err(format!(
            "observe: grid (B, H, W) and pos / goals (B, N, 2) expected, got {gshape:?}, {pshape:?}, {qshape:?}")));
    }
    if fov % 2 != 1 {
        return Err(PyValueError::new_err(format!("observe: fov must be odd, got {fov}")));
    }
    let (b, h, w, n) = (gshape[0], gshape[1], gshape[2], pshape[1]);
    for (k, rc) in p.chunks_exact(2).chain(q.chunks_exact(2)).enumerate() {
        if rc[0] < 0 || rc[1] < 0 || rc[0] >= h as i64 || rc[1] >= w as i64 {
            return Err(PyValueError::new_err(format!("observe: cell {k} ({}, {}) outside the {h}x{w} grid", rc[0], rc[1])));
        }
    }
    let buf = PyBuffer::<f32>::get(out)?;
    let want = [b, n, 4, fov, fov];
    if buf.readonly() || !buf.is_c_contiguous() || buf.shape() != want {
        return Err(PyValueError::new_err(format!(
            "observe: out must be a writable C-contiguous float32 array of shape {want:?}")));
    }
    let (ptr, len) = (buf.buf_ptr() as usize, buf.item_count());
    py.detach(move || {
        // SAFETY: `out` is a live, writable, C-contiguous float32 buffer of `len` items (checked
        // above) that the caller holds for the duration of this call.
        let o = unsafe { std::slice::from_raw_parts_mut(ptr as *mut f32, len) };
        observe::fill(&g, &p, &q, b, h, w, n, fov, o);
    });
    buf.release(py);
    Ok(())
}

#[pymodule]
fn pico_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(distance_maps, m)?)?;
    m.add_function(wrap_pyfunction!(guided_distance_maps, m)?)?;
    m.add_function(wrap_pyfunction!(odrmstar, m)?)?;
    m.add_function(wrap_pyfunction!(py_lacam, m)?)?;
    m.add_function(wrap_pyfunction!(observe_into, m)?)?;
    Ok(())
}
