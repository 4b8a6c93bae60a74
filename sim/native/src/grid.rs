//! The 4-connected grid and single-agent BFS distances, shared by the planner and Python.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

/// Cells are numbered row * w + col; u16 keeps joint coordinates small (maps up to 65535 cells).
pub type Cell = u16;

pub struct Grid {
    pub h: usize,
    pub w: usize,
    /// Per cell: the cells reachable in one step, staying first, then east, south, west, north
    /// (the action order of sim/actions.py). Obstacle cells have none.
    nbrs: Vec<[Cell; 5]>,
    n_nbrs: Vec<u8>,
}

impl Grid {
    /// `blocked[r * w + c]` is true for an obstacle.
    pub fn new(h: usize, w: usize, blocked: &[bool]) -> Result<Grid, String> {
        if h == 0 || w == 0 || blocked.len() != h * w {
            return Err(format!("grid must be non-empty with h*w cells, got {h}x{w}"));
        }
        if h * w > Cell::MAX as usize {
            return Err(format!("grid {h}x{w} has more than {} cells", Cell::MAX));
        }
        let mut nbrs = vec![[0 as Cell; 5]; h * w];
        let mut n_nbrs = vec![0u8; h * w];
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                if blocked[i] {
                    continue;
                }
                let mut k = 0;
                for (dr, dc) in [(0i64, 0i64), (0, 1), (1, 0), (0, -1), (-1, 0)] {
                    let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                    if rr < 0 || cc < 0 || rr >= h as i64 || cc >= w as i64 {
                        continue;
                    }
                    let j = rr as usize * w + cc as usize;
                    if !blocked[j] {
                        nbrs[i][k] = j as Cell;
                        k += 1;
                    }
                }
                n_nbrs[i] = k as u8;
            }
        }
        Ok(Grid { h, w, nbrs, n_nbrs })
    }

    pub fn cells(&self) -> usize {
        self.h * self.w
    }

    pub fn is_free(&self, c: usize) -> bool {
        self.n_nbrs[c] > 0
    }

    /// The out-neighbours of a free cell, itself (staying) first.
    #[inline]
    pub fn neighbors(&self, c: Cell) -> &[Cell] {
        &self.nbrs[c as usize][..self.n_nbrs[c as usize] as usize]
    }

    /// BFS distance from every cell to `goal`; -1 where unreachable (or `goal` is an obstacle).
    pub fn bfs(&self, goal: usize) -> Vec<i32> {
        let mut dist = vec![-1i32; self.cells()];
        if goal >= self.cells() || !self.is_free(goal) {
            return dist;
        }
        let mut queue = VecDeque::with_capacity(self.cells());
        dist[goal] = 0;
        queue.push_back(goal as Cell);
        while let Some(c) = queue.pop_front() {
            let d = dist[c as usize] + 1;
            for &n in &self.neighbors(c)[1..] {
                if dist[n as usize] < 0 {
                    dist[n as usize] = d;
                    queue.push_back(n);
                }
            }
        }
        dist
    }

    /// The least cost from every cell to `goal` when a move with action a (1..=4: east, south,
    /// west, north) into cell y costs `cost[a * cells + y]` (>= 1; sim.distance.move_costs):
    /// Dijkstra backwards from the goal. -1 where unreachable (or `goal` is an obstacle).
    pub fn guided(&self, goal: usize, cost: &[i32]) -> Vec<i32> {
        const DELTAS: [(i64, i64); 5] = [(0, 0), (0, 1), (1, 0), (0, -1), (-1, 0)];
        let n = self.cells();
        let mut dist = vec![-1i32; n];
        if goal >= n || !self.is_free(goal) {
            return dist;
        }
        let mut best = vec![i32::MAX; n];
        let mut heap = BinaryHeap::new();
        best[goal] = 0;
        heap.push(Reverse((0i32, goal)));
        while let Some(Reverse((d, y))) = heap.pop() {
            if dist[y] >= 0 {
                continue; // settled at a lower cost already
            }
            dist[y] = d;
            let (r, c) = ((y / self.w) as i64, (y % self.w) as i64);
            for (a, &(dr, dc)) in DELTAS.iter().enumerate().skip(1) {
                let (xr, xc) = (r - dr, c - dc); // the agent at x moves with `a` into y
                if xr < 0 || xc < 0 || xr >= self.h as i64 || xc >= self.w as i64 {
                    continue;
                }
                let x = xr as usize * self.w + xc as usize;
                if !self.is_free(x) || dist[x] >= 0 {
                    continue;
                }
                let nd = d + cost[a * n + y];
                if nd < best[x] {
                    best[x] = nd;
                    heap.push(Reverse((nd, x)));
                }
            }
        }
        dist
    }

    /// The individual policy: from each cell, the first neighbour one step closer to `goal`
    /// (the goal itself stays). Unreachable cells map to themselves and are never queried.
    pub fn policy(&self, dist: &[i32]) -> Vec<Cell> {
        (0..self.cells())
            .map(|c| {
                let d = dist[c];
                if d <= 0 {
                    return c as Cell;
                }
                *self.neighbors(c as Cell)
                    .iter()
                    .find(|&&n| dist[n as usize] == d - 1)
                    .expect("a reachable cell has a neighbour one step closer")
            })
            .collect()
    }
}
