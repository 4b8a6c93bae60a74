//! pico_native: the compiled core of PICO-ROS (Python module built with PyO3 and maturin).
//!
//! `distance_maps(grid, goals)` and `odrmstar(grid, starts, goals, eps, time_limit, memory_mb)`;
//! both release the GIL while they compute, so Python threads run them in parallel.
//! Cells are (row, col) int64 on the Python side; grids are bool, True = obstacle.

mod colset;
mod grid;
mod mstar;

use std::time::{Duration, Instant};

use numpy::ndarray::{Array3, ArrayView2};
use numpy::{IntoPyArray, PyArray3, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use grid::{Cell, Grid};
use mstar::{Fail, Problem};

fn to_grid(grid: ArrayView2<bool>) -> PyResult<Grid> {
    let (h, w) = grid.dim();
    let blocked: Vec<bool> = grid.iter().copied().collect();
    Grid::new(h, w, &blocked).map_err(PyValueError::new_err)
}

/// (N, 2) (row, col) cells -> cell ids, checking bounds and obstacles.
fn to_cells(g: &Grid, cells: ArrayView2<i64>, what: &str, free: bool) -> PyResult<Vec<Cell>> {
    if cells.ncols() != 2 {
        return Err(PyValueError::new_err(format!("{what} must have shape (N, 2), got {:?}", cells.dim())));
    }
    let mut out = Vec::with_capacity(cells.nrows());
    for (i, rc) in cells.rows().into_iter().enumerate() {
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
    grid: PyReadonlyArray2<'py, bool>,
    goals: PyReadonlyArray2<'py, i64>,
) -> PyResult<Bound<'py, PyArray3<i32>>> {
    let g = to_grid(grid.as_array())?;
    let goals = to_cells(&g, goals.as_array(), "goals", false)?;
    let (h, w) = (g.h, g.w);
    let flat: Vec<i32> = py.detach(|| goals.iter().flat_map(|&c| g.bfs(c as usize)).collect());
    let arr = Array3::from_shape_vec((goals.len(), h, w), flat).expect("N*H*W values");
    Ok(arr.into_pyarray(py))
}

/// Plans collision-free joint paths with ODrM*. `sequential` adds the constraint that makes a
/// plan executable when agents move one at a time in id order (see mstar::Problem).
///
/// Returns (status, paths, expanded, peak_bytes): status is "solved", "timeout",
/// "out_of_memory" or "no_solution"; paths is (N, T+1, 2) int64 (row, col) when solved, else
/// None.
#[pyfunction]
#[pyo3(signature = (grid, starts, goals, eps=2.0, time_limit=12.0, memory_mb=2048.0, sequential=false))]
fn odrmstar<'py>(
    py: Python<'py>,
    grid: PyReadonlyArray2<'py, bool>,
    starts: PyReadonlyArray2<'py, i64>,
    goals: PyReadonlyArray2<'py, i64>,
    eps: f64,
    time_limit: f64,
    memory_mb: f64,
    sequential: bool,
) -> PyResult<(String, Option<Bound<'py, PyArray3<i64>>>, u64, usize)> {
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
    let g = to_grid(grid.as_array())?;
    let starts = to_cells(&g, starts.as_array(), "starts", true)?;
    let goals = to_cells(&g, goals.as_array(), "goals", true)?;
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
    let w = g.w;
    let n = starts.len();
    let outcome = py.detach(|| {
        let dist: Vec<Vec<i32>> = goals.iter().map(|&c| g.bfs(c as usize)).collect();
        let policy = dist.iter().map(|d| g.policy(d)).collect();
        let prob = Problem { grid: &g, sequential, goals: goals.clone(), dist, policy };
        let deadline = start_clock + Duration::from_secs_f64(time_limit);
        let out = mstar::plan(&prob, &starts, eps, deadline, (memory_mb * 1024.0 * 1024.0) as usize);
        if std::env::var_os("PICO_MSTAR_DEBUG").is_some() {
            eprintln!("native end: {:?} after deadline", Instant::now().checked_duration_since(deadline));
        }
        out
    });
    let (status, paths) = match outcome.result {
        Ok(joint) => {
            let t = joint.len();
            let mut flat = vec![0i64; n * t * 2];
            for (s, coord) in joint.iter().enumerate() {
                for (a, &c) in coord.iter().enumerate() {
                    flat[(a * t + s) * 2] = (c as usize / w) as i64;
                    flat[(a * t + s) * 2 + 1] = (c as usize % w) as i64;
                }
            }
            let arr = Array3::from_shape_vec((n, t, 2), flat).expect("N*T*2 values");
            ("solved", Some(arr.into_pyarray(py)))
        }
        Err(Fail::Timeout) => ("timeout", None),
        Err(Fail::OutOfMemory) => ("out_of_memory", None),
        Err(Fail::NoSolution) => ("no_solution", None),
    };
    Ok((status.to_string(), paths, outcome.expanded, outcome.peak_bytes))
}

#[pymodule]
fn pico_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(distance_maps, m)?)?;
    m.add_function(wrap_pyfunction!(odrmstar, m)?)?;
    Ok(())
}
