//! LaCAM*: lazy constraints addition search for MAPF (Okumura, AAAI 2023 and IJCAI 2023),
//! with PIBT (Okumura et al. 2022) as the configuration generator.
//!
//! High-level search: a depth-first search over configurations (one cell per agent). Each
//! high-level node owns a lazily grown breadth-first tree of constraints ("agent k moves to
//! cell v"), over the agents in the node's priority order. Every visit of a node takes the next
//! constraint set from its tree, extends the tree by one more agent's possible moves and asks
//! PIBT for a successor configuration that honours the constraints. A node is dropped from the
//! open stack once its tree is exhausted, so every successor of every reached configuration is
//! tried in the end: the search is complete (it finds a plan whenever one exists, and says
//! "no solution" when none does). A configuration met again is pushed back on the stack and
//! the edge is recorded; when the goal is reached, the plan returned is the cheapest path over
//! every recorded edge (one Dijkstra pass; relaxing on every re-meeting, as LaCAM* does, cost
//! most of the time on dense maps before a plan exists). With `anytime` the search goes on
//! after the first plan, relaxes costs on every re-meeting and prunes nodes whose
//! cost-to-come plus heuristic is not below the best plan's cost, until the deadline or until
//! the open stack empties (then the plan is optimal for the cost below).
//!
//! PIBT uses LaCAM*'s swap rule: two agents that must pass each other where neither can step
//! aside (a corridor, a dead end) back off together to a place where they can.
//!
//! Cost (PRIMAL's, as in ODrM*): every agent pays 1 per step except staying on its own goal.
//! Which joint moves are allowed follows mstar::Conflicts: vertex and swap conflicts are never
//! allowed; `NoRotation` also forbids cycles of three or more agents each following the next,
//! and `IdOrder` forbids any agent entering the cell of a higher-id agent in the same step, so
//! every step runs unchanged under the id-order "pico" step rules. PIBT respects the rule as it
//! builds a configuration, and every generated configuration is checked once more in full.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap, VecDeque};
use std::time::Instant;

use crate::grid::{Cell, Grid};
use crate::mstar::{Conflicts, Fail};

const NONE: u32 = u32::MAX;

/// Chance that a re-met configuration sends the search back to the start instead (a random
/// restart, as LaCAM*'s code does at 0.001): it gets the search out of a region it keeps
/// circling in. At 0.01 the slowest 64-agent density-0.3 benchmark instance (id66) takes
/// 0.1-1.5 s over seeds 0-5, against 0.2 s to over 10 s at 0.001.
const RESTART_RATE: f32 = 0.01;

/// splitmix64: small, fast and seedable; the only source of randomness (tie-breaks, the order
/// in which a constraint tree lists an agent's moves).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// One node of a constraint tree: agents `who[k]` must move to `to[k]` (the first agents of the
/// high-level node's order).
struct Low {
    who: Vec<u16>,
    to: Vec<Cell>,
}

struct High {
    q: Box<[Cell]>,
    parent: u32,
    prio: Box<[f32]>,
    order: Box<[u16]>,
    tree: VecDeque<Low>,
    nbrs: Vec<(u32, u32)>, // every known successor and the step's cost (for rewiring)
    g: u64,
    h: u64,
    chain: u32, // next node with the same key hash
}

pub struct Outcome {
    pub result: Result<Vec<Vec<Cell>>, Fail>, // one configuration per step, start to goals
    pub nodes: u64,                          // high-level nodes (distinct configurations) made
    pub peak_bytes: usize,
}

#[derive(Clone, Copy)]
pub struct Options {
    pub conflicts: Conflicts,
    pub seed: u64,
    pub deadline: Instant,
    pub mem_cap: usize,
    pub anytime: bool,
}

fn hash_key(key: &[Cell]) -> u64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15 ^ key.len() as u64;
    for &c in key {
        h = (h ^ c as u64).wrapping_mul(0x1000_0000_01B3).rotate_left(23);
    }
    h ^ (h >> 29)
}

/// PIBT with constraints: scratch arrays sized to the map and the agents, reused for every
/// configuration.
struct Generator<'a> {
    grid: &'a Grid,
    dist: &'a [Vec<i32>],
    conflicts: Conflicts,
    occ_now: Vec<u32>,  // per cell: agent there in the current configuration
    occ_next: Vec<u32>, // per cell: agent that reserved it for the next one
    next: Vec<u32>,     // per agent: reserved cell, NONE = not yet assigned
    touched: Vec<Cell>, // cells written in occ_next (to clear them)
    goals: &'a [Cell],
    dbg: [u64; 3], // failed generations: constraints clash, PIBT stuck, final check
}

impl<'a> Generator<'a> {
    fn new(grid: &'a Grid, dist: &'a [Vec<i32>], goals: &'a [Cell], conflicts: Conflicts) -> Self {
        let n = goals.len();
        Generator {
            goals,
            grid,
            dist,
            conflicts,
            occ_now: vec![NONE; grid.cells()],
            occ_next: vec![NONE; grid.cells()],
            next: vec![NONE; n],
            touched: Vec::new(),
            dbg: [0; 3],
        }
    }

    /// A successor of `q` in which the constrained agents make their moves and the others
    /// move by PIBT in `order`; None when the constraints conflict or PIBT finds no valid one.
    fn generate(&mut self, q: &[Cell], order: &[u16], low: &Low, rng: &mut Rng) -> Option<Vec<Cell>> {
        for (a, &c) in q.iter().enumerate() {
            self.occ_now[c as usize] = a as u32;
        }
        let ok = self.fill(q, order, low, rng);
        let out = if ok {
            let q2: Vec<Cell> = self.next.iter().map(|&c| c as Cell).collect();
            let v = valid_step(&self.occ_now, q, &q2, self.conflicts);
            self.dbg[2] += !v as u64;
            v.then_some(q2)
        } else {
            None
        };
        for &c in q {
            self.occ_now[c as usize] = NONE;
        }
        for &c in &self.touched {
            self.occ_next[c as usize] = NONE;
        }
        self.touched.clear();
        self.next.iter_mut().for_each(|x| *x = NONE);
        out
    }

    fn fill(&mut self, q: &[Cell], order: &[u16], low: &Low, rng: &mut Rng) -> bool {
        for (&i, &v) in low.who.iter().zip(&low.to) {
            let (i, v) = (i as usize, v as usize);
            if self.occ_next[v] != NONE {
                self.dbg[0] += 1;
                return false; // two constrained agents on one cell
            }
            let j = self.occ_now[v];
            if j != NONE && j as usize != i && self.next[j as usize] == q[i] as u32 {
                self.dbg[0] += 1;
                return false; // constrained swap
            }
            self.reserve(i, v as Cell);
        }
        for &i in order {
            if self.next[i as usize] == NONE && !self.pibt(i as usize, q, rng) {
                self.dbg[1] += 1;
                return false;
            }
        }
        true
    }

    fn reserve(&mut self, i: usize, v: Cell) {
        self.occ_next[v as usize] = i as u32;
        self.next[i] = v as u32;
        self.touched.push(v);
    }

    /// PIBT's step for agent i: its moves by distance to go (random tie-breaks), the first free
    /// one wins; an agent standing there inherits i's priority and must move away (recursively),
    /// else i tries its next move. False (i stays) when no move works.
    ///
    /// With LaCAM*'s swap rule: when i and a neighbour must pass each other where neither can
    /// step aside (a corridor, a dead end), i backs off (its moves in reverse order) and pulls
    /// the neighbour into the cell it leaves, until they reach a place where they can pass.
    fn pibt(&mut self, i: usize, q: &[Cell], rng: &mut Rng) -> bool {
        let here = q[i];
        let nb = self.grid.neighbors(here);
        let mut cand = [(0f32, 0 as Cell); 5];
        for (k, &u) in nb.iter().enumerate() {
            // among moves of equal distance, prefer those that do not follow a higher id, which
            // the "pico" rules delay by a step once the plan is sequentialized
            let o = self.occ_now[u as usize];
            let late = self.conflicts == Conflicts::NoRotation && o != NONE && o as usize > i;
            cand[k] = (self.dist[i][u as usize] as f32 + 0.5 * rng.unit() + if late { 0.5 } else { 0.0 }, u);
        }
        let cand = &mut cand[..nb.len()];
        cand.sort_by(|a, b| a.0.total_cmp(&b.0));
        let puller = self.swap_partner(i, q, cand[0].1);
        if puller.is_some() {
            cand.reverse();
        }
        for (k, &(_, u)) in cand.iter().enumerate() {
            if self.occ_next[u as usize] != NONE {
                continue; // vertex conflict
            }
            let ak = self.occ_now[u as usize];
            let other = ak != NONE && ak as usize != i;
            if other {
                let ak = ak as usize;
                if self.next[ak] == here as u32 {
                    continue; // swap conflict
                }
                if !self.may_enter(i, ak, q) {
                    continue;
                }
            }
            self.reserve(i, u);
            if other && self.next[ak as usize] == NONE && !self.pibt(ak as usize, q, rng) {
                continue; // it could not make way; it now holds u itself
            }
            if let Some(j) = puller {
                // pull j into the cell i leaves, when i backed off and the move is allowed
                if k == 0
                    && self.next[j] == NONE
                    && self.occ_next[here as usize] == NONE
                    && u != q[j]
                    && self.may_enter(j, i, q)
                {
                    self.reserve(j, here);
                }
            }
            return true;
        }
        self.reserve(i, here);
        false
    }

    /// The agent i should swap places with (LaCAM*'s swap rule), given its best move `best`:
    /// the agent on `best` when they must pass each other and can, or a neighbour that wants
    /// to go where i goes while i must come back past it.
    fn swap_partner(&self, i: usize, q: &[Cell], best: Cell) -> Option<usize> {
        let here = q[i];
        if best == here {
            return None;
        }
        let j = self.occ_now[best as usize];
        if j != NONE {
            let j = j as usize;
            if self.next[j] == NONE && self.swap_required(i, j, here, best) && self.swap_possible(best, here) {
                return Some(j);
            }
        }
        for &u in &self.grid.neighbors(here)[1..] {
            let k = self.occ_now[u as usize];
            if k == NONE || u == best {
                continue;
            }
            if self.swap_required(k as usize, i, here, best) && self.swap_possible(best, here) {
                return Some(k as usize);
            }
        }
        None
    }

    /// The cells next to `v` that an agent pushed from `from` into `v` could go on to: not
    /// `from`, and not a dead end on which its own agent rests. Returns their count and one.
    fn exits(&self, v: Cell, from: Cell) -> (usize, Cell) {
        let (mut n, mut last) = (0, v);
        for &u in &self.grid.neighbors(v)[1..] {
            let a = self.occ_now[u as usize];
            let parked = self.grid.neighbors(u).len() == 2 && a != NONE && self.goals[a as usize] == u;
            if u != from && !parked {
                n += 1;
                last = u;
            }
        }
        (n, last)
    }

    /// Must `pusher` (on `vp`) and `puller` (on `vq`) swap? Follows the pusher pushing the
    /// puller ahead along a corridor; if a side exit opens, plain PIBT can pass them.
    fn swap_required(&self, pusher: usize, puller: usize, vp: Cell, vq: Cell) -> bool {
        let d = |a: usize, c: Cell| self.dist[a][c as usize];
        let (mut vp, mut vq) = (vp, vq);
        while d(pusher, vq) < d(pusher, vp) {
            let (n, next) = self.exits(vq, vp);
            if n >= 2 {
                return false;
            }
            if n == 0 {
                break;
            }
            vp = vq;
            vq = next;
        }
        d(puller, vp) < d(puller, vq) && (d(pusher, vp) == 0 || d(pusher, vq) < d(pusher, vp))
    }

    /// Can the agent on `vq` back off from `vp` far enough to reach a place where two can pass?
    fn swap_possible(&self, vp0: Cell, vq0: Cell) -> bool {
        let (mut vp, mut vq) = (vp0, vq0);
        for _ in 0..self.grid.cells() {
            if vq == vp0 {
                return false;
            }
            let (n, next) = self.exits(vq, vp);
            if n >= 2 {
                return true;
            }
            if n == 0 {
                return false;
            }
            vp = vq;
            vq = next;
        }
        false
    }

    /// May agent i move into the cell that agent k leaves in this step?
    fn may_enter(&self, i: usize, k: usize, q: &[Cell]) -> bool {
        match self.conflicts {
            Conflicts::Primal => true,
            Conflicts::IdOrder => k < i,
            Conflicts::NoRotation => {
                // i -> k -> (whoever stands where k goes) -> ...: a cycle back to i is a rotation
                let mut x = k;
                for _ in 0..q.len() {
                    if x == i {
                        return false;
                    }
                    let nx = self.next[x];
                    if nx == NONE || nx == q[x] as u32 {
                        return true;
                    }
                    let y = self.occ_now[nx as usize];
                    if y == NONE {
                        return true;
                    }
                    x = y as usize;
                }
                true
            }
        }
    }
}

/// Is q -> q2 a valid joint move under `conflicts`? `occ_now[c]` is the agent on cell c in q.
/// q2 must be one step from q for every agent (PIBT only proposes neighbours).
fn valid_step(occ_now: &[u32], q: &[Cell], q2: &[Cell], conflicts: Conflicts) -> bool {
    let n = q.len();
    let mut seen: Vec<Cell> = q2.to_vec();
    seen.sort_unstable();
    if seen.windows(2).any(|w| w[0] == w[1]) {
        return false;
    }
    // leader[a]: the agent whose cell a moves into (a follows it), NONE if none
    let mut leader = vec![NONE; n];
    for a in 0..n {
        if q2[a] == q[a] {
            continue;
        }
        let b = occ_now[q2[a] as usize];
        if b == NONE {
            continue;
        }
        let b = b as usize;
        if q2[b] == q[a] {
            return false; // swap
        }
        if conflicts == Conflicts::IdOrder && b > a {
            return false;
        }
        leader[a] = b as u32;
    }
    if conflicts == Conflicts::NoRotation {
        // every agent has at most one leader and one follower: walks are chains or cycles
        let mut state = vec![0u8; n]; // 0 new, 1 on this walk, 2 done
        for s in 0..n {
            let mut a = s;
            while state[a] == 0 {
                state[a] = 1;
                if leader[a] == NONE {
                    break;
                }
                a = leader[a] as usize;
            }
            if state[a] == 1 && leader[a] != NONE {
                return false; // came back to this walk: a cycle (swaps are excluded above)
            }
            let mut b = s;
            while state[b] == 1 {
                state[b] = 2;
                if leader[b] == NONE {
                    break;
                }
                b = leader[b] as usize;
            }
        }
    }
    true
}

struct Search<'a> {
    dist: &'a [Vec<i32>],
    goals: &'a [Cell],
    nodes: Vec<High>,
    table: HashMap<u64, u32>,
    mem: usize,
    peak: usize,
    mem_cap: usize,
}

impl Search<'_> {
    fn charge(&mut self, bytes: usize) -> Result<(), Fail> {
        self.mem += bytes;
        self.peak = self.peak.max(self.mem);
        if self.mem > self.mem_cap {
            Err(Fail::OutOfMemory)
        } else {
            Ok(())
        }
    }

    fn find(&self, q: &[Cell]) -> Option<u32> {
        let mut v = *self.table.get(&hash_key(q))?;
        while v != NONE {
            if *self.nodes[v as usize].q == *q {
                return Some(v);
            }
            v = self.nodes[v as usize].chain;
        }
        None
    }

    fn heuristic(&self, q: &[Cell]) -> u64 {
        q.iter().enumerate().map(|(a, &c)| self.dist[a][c as usize] as u64).sum()
    }

    /// A new node for q reached from `parent` (NONE for the start), with PIBT's dynamic
    /// priorities: an agent off its goal gains 1 per step, one on it falls back to its fraction.
    fn add(&mut self, q: Vec<Cell>, parent: u32, g: u64) -> Result<u32, Fail> {
        let n = q.len();
        let prio: Box<[f32]> = if parent == NONE {
            (0..n).map(|a| self.dist[a][q[a] as usize] as f32 / n as f32).collect()
        } else {
            let pp = &self.nodes[parent as usize].prio;
            (0..n)
                .map(|a| if q[a] != self.goals[a] { pp[a] + 1.0 } else { pp[a] - pp[a].floor() })
                .collect()
        };
        let mut order: Vec<u16> = (0..n as u16).collect();
        order.sort_by(|&a, &b| prio[b as usize].total_cmp(&prio[a as usize])); // stable: ids break ties
        let h = self.heuristic(&q);
        let id = self.nodes.len() as u32;
        let key = hash_key(&q);
        let chain = self.table.insert(key, id).unwrap_or(NONE);
        self.charge(std::mem::size_of::<High>() + n * 8 + 32 + low_bytes(0))?;
        let mut tree = VecDeque::new();
        tree.push_back(Low { who: Vec::new(), to: Vec::new() });
        self.nodes.push(High {
            q: q.into_boxed_slice(),
            parent,
            prio,
            order: order.into_boxed_slice(),
            tree,
            nbrs: Vec::new(),
            g,
            h,
            chain,
        });
        Ok(id)
    }

    /// Records the edge u -> v (once).
    fn add_edge(&mut self, u: u32, v: u32) {
        if !self.nodes[u as usize].nbrs.iter().any(|&(x, _)| x == v) {
            let c = step_cost(&self.nodes[u as usize].q, &self.nodes[v as usize].q, self.goals);
            self.nodes[u as usize].nbrs.push((v, c as u32));
            self.mem += 8;
        }
    }

    /// Relaxes costs through the known edges from the nodes in `heap` (Dijkstra): a node whose
    /// cost drops takes the cheaper parent and, while a plan of cost `best` is known, goes back
    /// on the open stack if it can still lead to a cheaper one.
    fn relax(&mut self, mut heap: BinaryHeap<Reverse<(u64, u32)>>, open: &mut Vec<u32>, best: Option<u64>) {
        while let Some(Reverse((g, x))) = heap.pop() {
            if g > self.nodes[x as usize].g {
                continue;
            }
            for k in 0..self.nodes[x as usize].nbrs.len() {
                let (y, c) = self.nodes[x as usize].nbrs[k];
                let gy = g + c as u64;
                if gy < self.nodes[y as usize].g {
                    let node = &mut self.nodes[y as usize];
                    node.g = gy;
                    node.parent = x;
                    heap.push(Reverse((gy, y)));
                    if best.is_some_and(|b| gy + node.h < b) {
                        open.push(y);
                    }
                }
            }
        }
    }

    /// Cheapest costs and parents from the start (node 0) over every known edge.
    fn shortest_tree(&mut self) {
        for node in self.nodes.iter_mut().skip(1) {
            node.g = u64::MAX;
        }
        self.nodes[0].g = 0;
        self.relax(BinaryHeap::from(vec![Reverse((0, 0))]), &mut Vec::new(), None);
    }

    fn path(&self, mut v: u32) -> Vec<Vec<Cell>> {
        let mut out = Vec::new();
        while v != NONE {
            out.push(self.nodes[v as usize].q.to_vec());
            v = self.nodes[v as usize].parent;
        }
        out.reverse();
        out
    }
}

/// Plans every agent from `starts` to `goals` (`dist[a]` the BFS distance map of agent a's goal).
///
/// Agents in different connected components of the map never meet, so each component's agents
/// are planned on their own (ids keep their order) and the plans are put side by side: a small
/// closed pocket with a puzzle inside is then solved on its own instead of inside the joint
/// space of every agent.
pub fn plan(grid: &Grid, starts: &[Cell], goals: &[Cell], dist: &[Vec<i32>], opt: &Options) -> Outcome {
    let n = starts.len();
    if (0..n).any(|a| dist[a][starts[a] as usize] < 0) {
        return Outcome { result: Err(Fail::NoSolution), nodes: 0, peak_bytes: 0 };
    }
    // group agents by the component of their start (the goal is in the same one)
    let mut label = vec![NONE; grid.cells()];
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for a in 0..n {
        let c = starts[a] as usize;
        if label[c] == NONE {
            let g = groups.len() as u32;
            for (x, &d) in grid.bfs(c).iter().enumerate() {
                if d >= 0 {
                    label[x] = g;
                }
            }
            groups.push(Vec::new());
        }
        groups[label[c] as usize].push(a);
    }
    let (mut nodes, mut peak, mut used) = (0u64, 0usize, 0usize);
    let mut parts: Vec<(Vec<usize>, Vec<Vec<Cell>>)> = Vec::new();
    for (k, ids) in groups.into_iter().enumerate() {
        let st: Vec<Cell> = ids.iter().map(|&a| starts[a]).collect();
        let gl: Vec<Cell> = ids.iter().map(|&a| goals[a]).collect();
        let ds: Vec<Vec<i32>> = ids.iter().map(|&a| dist[a].clone()).collect();
        let sub = Options { seed: opt.seed.wrapping_add(k as u64), mem_cap: opt.mem_cap.saturating_sub(used), ..*opt };
        let mut s = Search { dist: &ds, goals: &gl, nodes: Vec::new(), table: HashMap::new(), mem: 0, peak: 0, mem_cap: sub.mem_cap };
        let result = search(&mut s, grid, &st, &sub);
        nodes += s.nodes.len() as u64;
        peak = peak.max(used + s.peak);
        used += s.mem;
        if s.peak > 1 << 20 {
            let (v, t) = (std::mem::take(&mut s.nodes), std::mem::take(&mut s.table));
            std::thread::spawn(move || drop((v, t))); // freeing millions of nodes: off the caller's clock
        }
        match result {
            Ok(path) => parts.push((ids, path)),
            Err(f) => return Outcome { result: Err(f), nodes, peak_bytes: peak },
        }
    }
    // side by side: each part waits on its goals once done
    let t = parts.iter().map(|(_, p)| p.len()).max().unwrap_or(1);
    let mut joint = vec![starts.to_vec(); t];
    for (ids, path) in &parts {
        for (step, q) in joint.iter_mut().enumerate() {
            let c = &path[step.min(path.len() - 1)];
            for (k, &a) in ids.iter().enumerate() {
                q[a] = c[k];
            }
        }
    }
    Outcome { result: Ok(joint), nodes, peak_bytes: peak }
}

fn search(s: &mut Search, grid: &Grid, starts: &[Cell], opt: &Options) -> Result<Vec<Vec<Cell>>, Fail> {
    let n = starts.len();
    let mut rng = Rng(opt.seed ^ 0x5DEE_CE66_D1CE_4E5B);
    let mut gen = Generator::new(grid, s.dist, s.goals, opt.conflicts);
    let start = s.add(starts.to_vec(), NONE, 0)?;
    let mut open: Vec<u32> = vec![start];
    let mut goal: Option<u32> = (*starts == *s.goals).then_some(start);
    let mut iter: u64 = 0;
    let (mut fails, mut known_hits) = (0u64, 0u64);
    while let Some(&top) = open.last() {
        if goal.is_some() && !opt.anytime {
            break;
        }
        iter += 1;
        if iter % 32 == 0 && Instant::now() >= opt.deadline {
            break;
        }
        let best = goal.map(|v| s.nodes[v as usize].g);
        let node = &s.nodes[top as usize];
        if best.is_some_and(|b| node.g + node.h >= b) {
            open.pop(); // cannot lead to a cheaper plan (the goal itself included)
            continue;
        }
        let Some(low) = s.nodes[top as usize].tree.pop_front() else {
            open.pop(); // every successor tried
            continue;
        };
        let depth = low.who.len();
        s.mem -= low_bytes(depth);
        if depth < n {
            // the next agent in the order gets each of its moves as a constraint, in random order
            let node = &s.nodes[top as usize];
            let i = node.order[depth];
            let q = &node.q;
            let here = q[i as usize];
            let mut moves: Vec<Cell> = grid.neighbors(here).to_vec();
            for k in (1..moves.len()).rev() {
                moves.swap(k, rng.below(k + 1));
            }
            // a move onto a constrained agent's cell, or swapping with one, can never give a
            // valid configuration, nor can any deeper constraint set below it: not listed
            moves.retain(|&v| {
                !low.who.iter().zip(&low.to).any(|(&w, &t)| t == v || (q[w as usize] == v && t == here))
            });
            s.charge(moves.len() * low_bytes(depth + 1))?;
            for v in moves {
                let mut who = Vec::with_capacity(depth + 1);
                who.extend_from_slice(&low.who);
                who.push(i);
                let mut to = Vec::with_capacity(depth + 1);
                to.extend_from_slice(&low.to);
                to.push(v);
                s.nodes[top as usize].tree.push_back(Low { who, to });
            }
        }
        let q2 = {
            let node = &s.nodes[top as usize];
            gen.generate(&node.q, &node.order, &low, &mut rng)
        };
        let Some(q2) = q2 else {
            fails += 1;
            continue;
        };
        match s.find(&q2) {
            Some(known) => {
                known_hits += 1;
                s.add_edge(top, known);
                if best.is_some() {
                    let g = s.nodes[top as usize].g;
                    s.relax(BinaryHeap::from(vec![Reverse((g, top))]), &mut open, best);
                }
                // LaCAM*: go on from the known configuration, now and then from the start
                open.push(if rng.unit() < RESTART_RATE { start } else { known });
            }
            None => {
                let c = step_cost(&s.nodes[top as usize].q, &q2, s.goals);
                let g = s.nodes[top as usize].g + c;
                let is_goal = *q2 == *s.goals;
                let v = s.add(q2, top, g)?;
                s.nodes[top as usize].nbrs.push((v, c as u32));
                open.push(v);
                if is_goal && goal.is_none() {
                    goal = Some(v);
                    s.shortest_tree(); // the cheapest plan through every configuration met so far
                }
            }
        }
    }
    // PICO_LACAM_DEBUG=1: where the iterations went (tuning aid)
    if std::env::var_os("PICO_LACAM_DEBUG").is_some() {
        eprintln!("lacam: {iter} iterations, {} nodes, {fails} failed generations {:?}, {known_hits} known, mem {}", s.nodes.len(), gen.dbg, s.mem);
    }
    match goal {
        Some(v) => Ok(s.path(v)),
        None if open.is_empty() => Err(Fail::NoSolution),
        None => Err(Fail::Timeout),
    }
}

/// Bytes charged for a constraint-tree node of `depth` constraints.
fn low_bytes(depth: usize) -> usize {
    std::mem::size_of::<Low>() + 3 * depth + 16
}

/// PRIMAL's step cost: agents that are not staying on their own goal.
fn step_cost(a: &[Cell], b: &[Cell], goals: &[Cell]) -> u64 {
    (0..a.len()).filter(|&i| !(a[i] == goals[i] && b[i] == goals[i])).count() as u64
}
