//! ODrM*: M* (subdimensional expansion) with operator decomposition, recursive collision sets
//! and an inflated heuristic, after Wagner & Choset and the C++ od_mstar that PRIMAL ships.
//!
//! Costs follow PRIMAL: every agent pays 1 per step, except staying on its own goal (0).
//! Vertex and swap conflicts are forbidden; following into a cell vacated in the same step is
//! allowed.
//!
//! A planner owns the agents of one collision group (the top-level planner owns all). Vertices
//! are joint coordinates; an intermediate (OD) vertex also carries the new cells of the first
//! k agents. Each vertex keeps its collision set: agents outside it follow their individual
//! shortest-path policy, each disjoint group of size < n asks a memoised sub-planner for its
//! next joint step, and a group of all n agents branches over every move, one agent at a time.
//! A collision found at a successor joins the collision sets of its explored predecessors
//! (back-propagation), which re-opens them.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::time::Instant;

use smallvec::SmallVec;

use crate::colset::{members, ColSet};
use crate::grid::{Cell, Grid};

const NONE: u32 = u32::MAX;

/// Joint coordinates on the stack (up to 64 agents plus their assigned moves).
type Coord = SmallVec<[Cell; 128]>;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fail {
    Timeout,
    OutOfMemory,
    NoSolution,
}

/// What every planner of one query shares read-only: the grid and each agent's goal, distance
/// map and individual policy (global agent ids).
/// Which joint moves are conflicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Conflicts {
    /// PRIMAL's: vertex and swap conflicts; any follow and any rotation are allowed.
    Primal,
    /// Also rotations of three or more agents, so a plan runs under the id-order rules once
    /// each step is split into sub-steps (follows resolve head first; a rotation never does).
    NoRotation,
    /// Also following a higher-id agent into the cell it leaves: each step of the plan runs
    /// unchanged when agents move one at a time in id order (sim.rules "pico").
    IdOrder,
}

pub struct Problem<'a> {
    pub grid: &'a Grid,
    pub conflicts: Conflicts,
    pub goals: Vec<Cell>,
    pub dist: Vec<Vec<i32>>,
    pub policy: Vec<Vec<Cell>>,
}

/// Mutable state shared by the planners of one query: limits, counters, the sub-planner memo
/// and scratch arrays for collision checks.
struct Ctx {
    deadline: Instant,
    mem: usize,
    peak: usize,
    mem_cap: usize,
    expanded: u64,
    eps: f64,
    subplanners: Vec<Option<Box<Planner>>>,
    index: HashMap<Vec<u32>, usize>,
    stamp: u32,
    occ_new: Vec<(u32, u32)>, // (stamp, agent) per cell: who arrives there
    occ_old: Vec<(u32, u32)>, // (stamp, agent) per cell: who leaves it
}

impl Ctx {
    fn charge(&mut self, bytes: usize) -> Result<(), Fail> {
        self.mem += bytes;
        self.peak = self.peak.max(self.mem);
        if self.mem > self.mem_cap {
            Err(Fail::OutOfMemory)
        } else {
            Ok(())
        }
    }

    fn check_time(&self) -> Result<(), Fail> {
        if Instant::now() >= self.deadline {
            Err(Fail::Timeout)
        } else {
            Ok(())
        }
    }
}

struct Vertex {
    key: u32, // offset of the key in Planner::keys: n base cells, then k assigned new cells
    k: u16,   // agents already assigned a move (0 = standard vertex)
    open: bool,
    closed: bool,
    updated: u32, // planning iteration that last reset this vertex
    cost: f64,
    h: f64,
    back_ptr: u32,
    forward: u32, // successor on a known path to the goal (the goal points at itself)
    chain: u32,   // next vertex with the same key hash
    back_prop: SmallVec<[u32; 4]>, // every explored predecessor
    col_set: ColSet,
    gen_set: ColSet,
}

#[derive(PartialEq)]
struct OpenItem {
    f: f64,
    h: f64,
    v: u32,
}

impl Eq for OpenItem {}

impl Ord for OpenItem {
    // BinaryHeap is a max-heap: the smallest f comes first, ties go to the smaller h (deeper).
    fn cmp(&self, o: &Self) -> Ordering {
        o.f.total_cmp(&self.f).then(o.h.total_cmp(&self.h)).then(o.v.cmp(&self.v))
    }
}

impl PartialOrd for OpenItem {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

const OPEN_ITEM_BYTES: usize = std::mem::size_of::<OpenItem>();

struct Planner {
    ids: Vec<usize>, // global agent ids, ascending
    n: usize,
    nw: usize, // words per collision-set group
    goal: Vec<Cell>,
    verts: Vec<Vertex>,
    keys: Vec<Cell>,
    table: HashMap<u64, u32, BuildIdentity>,
    iter: u32,
}

/// The table is keyed by a hash we already mixed, so the map's own hasher passes it through.
#[derive(Default, Clone, Copy)]
struct BuildIdentity;
#[derive(Default)]
struct IdentityHasher(u64);
impl std::hash::Hasher for IdentityHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, _: &[u8]) {
        unreachable!("only u64 keys")
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = x;
    }
}
impl std::hash::BuildHasher for BuildIdentity {
    type Hasher = IdentityHasher;
    fn build_hasher(&self) -> IdentityHasher {
        IdentityHasher(0)
    }
}

/// Bytes per slot of the vertex table: u64 key, u32 value, control byte, load-factor slack.
const TABLE_SLOT_BYTES: usize = 16;

/// Makes room for `extra` more items, doubling as Vec does, and charges the new capacity first.
fn reserve<T>(v: &mut Vec<T>, extra: usize, ctx: &mut Ctx) -> Result<(), Fail> {
    if v.len() + extra > v.capacity() {
        let new_cap = (v.capacity() * 2).max(v.len() + extra).max(64);
        ctx.charge((new_cap - v.capacity()) * std::mem::size_of::<T>())?;
        v.reserve_exact(new_cap - v.len());
    }
    Ok(())
}

fn hash_key(key: &[Cell]) -> u64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15 ^ key.len() as u64;
    for &c in key {
        h = (h ^ c as u64).wrapping_mul(0x1000_0000_01B3).rotate_left(23);
    }
    h ^ (h >> 29)
}

impl Planner {
    fn new(ids: Vec<usize>, prob: &Problem) -> Planner {
        let n = ids.len();
        Planner {
            goal: ids.iter().map(|&i| prob.goals[i]).collect(),
            nw: n.div_ceil(64),
            n,
            ids,
            verts: Vec::new(),
            keys: Vec::new(),
            table: HashMap::with_hasher(BuildIdentity),
            iter: 0,
        }
    }

    fn key(&self, v: u32) -> &[Cell] {
        let vx = &self.verts[v as usize];
        &self.keys[vx.key as usize..vx.key as usize + self.n + vx.k as usize]
    }

    /// The vertex of `key` (n base cells + k assigned cells), created if new, reset if it was
    /// last touched by an earlier search of this planner.
    fn vertex(&mut self, ctx: &mut Ctx, prob: &Problem, key: &[Cell]) -> Result<u32, Fail> {
        let hash = hash_key(key);
        let mut v = *self.table.get(&hash).unwrap_or(&NONE);
        while v != NONE && self.key(v) != key {
            v = self.verts[v as usize].chain;
        }
        if v == NONE {
            // Charge the arrays' growth before they grow: doubling a big array is where the
            // memory goes, and the cap must stop it before the allocation, not after.
            reserve(&mut self.verts, 1, ctx)?;
            reserve(&mut self.keys, key.len(), ctx)?;
            if self.table.len() == self.table.capacity() {
                let slots = self.table.capacity().max(16);
                ctx.charge(slots * TABLE_SLOT_BYTES)?;
                self.table.reserve(slots);
            }
            v = self.verts.len() as u32;
            let k = key.len() - self.n;
            let mut h = 0.0;
            for (i, &c) in key.iter().enumerate() {
                // assigned agents count from their new cell, the others from their base cell
                if i < self.n && i < k {
                    continue;
                }
                let a = if i < self.n { i } else { i - self.n };
                h += prob.dist[self.ids[a]][c as usize] as f64;
            }
            let chain = self.table.insert(hash, v).unwrap_or(NONE);
            self.verts.push(Vertex {
                key: self.keys.len() as u32,
                k: k as u16,
                open: false,
                closed: false,
                updated: self.iter,
                cost: f64::INFINITY,
                h: h * ctx.eps,
                back_ptr: NONE,
                forward: NONE,
                chain,
                back_prop: SmallVec::new(),
                col_set: ColSet::default(),
                gen_set: ColSet::default(),
            });
            self.keys.extend_from_slice(key);
        } else {
            let vx = &mut self.verts[v as usize];
            if vx.updated < self.iter {
                vx.updated = self.iter;
                vx.open = false;
                vx.closed = false;
                vx.cost = f64::INFINITY;
                vx.back_ptr = NONE;
                vx.back_prop.clear();
            }
        }
        Ok(v)
    }

    /// Cost of the edge between two vertices of this planner (u's successor v).
    fn edge_cost(&self, u: u32, v: u32) -> f64 {
        let (ku, kv) = (self.key(u), self.key(v));
        let n = self.n;
        let (mu, mv) = (self.verts[u as usize].k as usize, self.verts[v as usize].k as usize);
        let step = |a: usize, from: Cell, to: Cell| -> f64 {
            if from == to && to == self.goal[a] {
                0.0
            } else {
                1.0
            }
        };
        if mu == 0 && mv == 0 {
            (0..n).map(|a| step(a, ku[a], kv[a])).sum()
        } else {
            // one agent (index mu) gets its move
            let to = if mv == 0 { kv[mu] } else { kv[n + mu] };
            step(mu, ku[mu], to)
        }
    }

    /// Runs one A* search from the standard coordinate `init` until it reaches the goal or a
    /// vertex already on a known path to the goal; returns the vertex where it stopped, with
    /// `forward` pointers set along the whole path.
    fn find_path(&mut self, ctx: &mut Ctx, prob: &Problem, init: &[Cell]) -> Result<u32, Fail> {
        self.iter += 1;
        let root = self.vertex(ctx, prob, init)?;
        {
            let r = &mut self.verts[root as usize];
            r.back_ptr = root;
            r.cost = 0.0;
            r.open = true;
        }
        let mut open = BinaryHeap::new();
        open.push(OpenItem { f: self.verts[root as usize].h, h: self.verts[root as usize].h, v: root });
        ctx.mem += OPEN_ITEM_BYTES;
        let result = self.search(ctx, prob, &mut open);
        ctx.mem -= open.len() * OPEN_ITEM_BYTES;
        result
    }

    fn search(&mut self, ctx: &mut Ctx, prob: &Problem, open: &mut BinaryHeap<OpenItem>) -> Result<u32, Fail> {
        while let Some(item) = open.pop() {
            ctx.mem -= OPEN_ITEM_BYTES;
            ctx.check_time()?;
            let v = item.v;
            let vx = &mut self.verts[v as usize];
            if item.f != vx.cost + vx.h {
                continue; // stale entry: the vertex was pushed again with a lower cost
            }
            vx.open = false;
            if vx.closed {
                continue;
            }
            if vx.k == 0 && vx.forward == NONE && self.key(v) == &self.goal[..] {
                self.verts[v as usize].forward = v;
            }
            if self.verts[v as usize].forward != NONE {
                self.trace_back(v);
                return Ok(v);
            }
            self.expand(ctx, prob, open, v)?;
        }
        Err(Fail::NoSolution)
    }

    /// Sets forward pointers from the root to v and the exact cost-to-go on the way, so later
    /// searches of this planner can stop as soon as they touch this path.
    fn trace_back(&mut self, v: u32) {
        let (mut cur, mut succ) = (v, self.verts[v as usize].forward);
        loop {
            self.verts[cur as usize].forward = succ;
            self.verts[cur as usize].h = if cur == succ { 0.0 } else { self.verts[succ as usize].h + self.edge_cost(cur, succ) };
            let back = self.verts[cur as usize].back_ptr;
            if back == cur {
                break;
            }
            succ = cur;
            cur = back;
        }
    }

    /// The next standard coordinate on the cached path from vertex v.
    fn step_from(&self, v: u32) -> &[Cell] {
        let mut v = v;
        loop {
            let f = self.verts[v as usize].forward;
            if self.verts[f as usize].k == 0 {
                return self.key(f);
            }
            v = f;
        }
    }

    /// The next joint step of this planner's agents from standard coordinate `init`, along a
    /// path to their goals (searched now unless already known).
    fn get_step(&mut self, ctx: &mut Ctx, prob: &Problem, init: &[Cell], out: &mut Coord) -> Result<(), Fail> {
        let v = self.vertex(ctx, prob, init)?;
        if self.verts[v as usize].forward == NONE {
            self.find_path(ctx, prob, init)?;
        }
        out.clear();
        out.extend_from_slice(self.step_from(v));
        Ok(())
    }

    fn expand(&mut self, ctx: &mut Ctx, prob: &Problem, open: &mut BinaryHeap<OpenItem>, v: u32) -> Result<(), Fail> {
        ctx.expanded += 1;
        let (n, nw) = (self.n, self.nw);
        let vx = &mut self.verts[v as usize];
        vx.closed = true;
        let k = vx.k as usize;
        let mut gen = ColSet::to_expand(&vx.col_set, &vx.gen_set, nw);
        if gen.is_full(nw, n) {
            // everyone is coupled: nothing a sub-planner could have cached
            gen = vx.col_set.clone();
        }
        let mut found = ColSet::default(); // collisions met at the successors
        let base: Coord = SmallVec::from_slice(self.key(v));
        if k > 0 || gen.is_full(nw, n) {
            // operator decomposition: agent k takes each of its moves in turn
            let (c, assigned) = (&base[..n], &base[n..]);
            let from = c[k];
            let mut succ = Coord::new();
            for &to in prob.grid.neighbors(from) {
                let mut hit = false;
                for j in 0..k {
                    let follow = if prob.conflicts == Conflicts::IdOrder {
                        assigned[j] == from
                    } else {
                        c[j] == to && assigned[j] == from
                    };
                    if assigned[j] == to || follow {
                        found.add(&ColSet::pair(nw, j, k), nw);
                        hit = true;
                    }
                }
                if hit {
                    continue;
                }
                succ.clear();
                if k + 1 < n {
                    succ.extend_from_slice(&base);
                    succ.push(to);
                } else {
                    succ.extend_from_slice(assigned);
                    succ.push(to);
                    if prob.conflicts == Conflicts::NoRotation {
                        let rot = rotations(ctx, c, &succ, nw);
                        if !rot.is_empty() {
                            found.add(&rot, nw);
                            continue;
                        }
                    }
                }
                let cost = if from == to && to == self.goal[k] { 0.0 } else { 1.0 };
                self.visit(ctx, prob, open, v, &succ, cost, &gen, &mut found)?;
            }
        } else {
            // one successor: policy moves, and the next step of each group's sub-planner
            let mut step: Coord = (0..n).map(|a| prob.policy[self.ids[a]][base[a] as usize]).collect();
            let mut sub_init = Coord::new();
            let mut sub_step = Coord::new();
            for g in gen.groups(nw) {
                let local = members(g);
                let global: SmallVec<[u32; 16]> = local.iter().map(|&a| self.ids[a] as u32).collect();
                let pid = match ctx.index.get(&global[..]) {
                    Some(&p) => p,
                    None => {
                        let p = Planner::new(global.iter().map(|&a| a as usize).collect(), prob);
                        ctx.charge(std::mem::size_of::<Planner>() + 64)?;
                        ctx.subplanners.push(Some(Box::new(p)));
                        ctx.index.insert(global.to_vec(), ctx.subplanners.len() - 1);
                        ctx.subplanners.len() - 1
                    }
                };
                sub_init.clear();
                sub_init.extend(local.iter().map(|&a| base[a]));
                let mut sub = ctx.subplanners[pid].take().expect("sub-planners never nest into themselves");
                let r = sub.get_step(ctx, prob, &sub_init, &mut sub_step);
                ctx.subplanners[pid] = Some(sub);
                match r {
                    Ok(()) => {}
                    Err(Fail::NoSolution) => {
                        // this group cannot reach its goals from here: a dead end
                        return self.back_prop(ctx, open, v, &found);
                    }
                    Err(e) => return Err(e),
                }
                for (&a, &c) in local.iter().zip(&sub_step) {
                    step[a] = c;
                }
            }
            let mut col = collisions(ctx, &base[..n], &step, nw, prob.conflicts == Conflicts::IdOrder);
            if col.is_empty() && prob.conflicts == Conflicts::NoRotation {
                col = rotations(ctx, &base[..n], &step, nw);
            }
            if !col.is_empty() {
                found.add(&col, nw);
            } else {
                let cost = (0..n).filter(|&a| !(base[a] == step[a] && step[a] == self.goal[a])).count() as f64;
                self.visit(ctx, prob, open, v, &step, cost, &gen, &mut found)?;
            }
        }
        self.back_prop(ctx, open, v, &found)
    }

    /// Relaxes the collision-free successor `key` of v.
    #[allow(clippy::too_many_arguments)]
    fn visit(
        &mut self,
        ctx: &mut Ctx,
        prob: &Problem,
        open: &mut BinaryHeap<OpenItem>,
        v: u32,
        key: &[Cell],
        cost: f64,
        gen: &ColSet,
        found: &mut ColSet,
    ) -> Result<(), Fail> {
        let nw = self.nw;
        let s = self.vertex(ctx, prob, key)?;
        let new_cost = self.verts[v as usize].cost + cost;
        let parent_col = if key.len() > self.n { Some(self.verts[v as usize].col_set.clone()) } else { None };
        let sx = &mut self.verts[s as usize];
        // a successor's known collisions reach v now, not only when it collides again
        found.add(&sx.col_set, nw);
        if !sx.back_prop.contains(&v) {
            let before = if sx.back_prop.spilled() { sx.back_prop.capacity() } else { 0 };
            sx.back_prop.push(v);
            let after = if sx.back_prop.spilled() { sx.back_prop.capacity() } else { 0 };
            ctx.charge((after - before) * 4)?;
        }
        let sx = &mut self.verts[s as usize];
        if sx.closed || new_cost >= sx.cost {
            return Ok(());
        }
        sx.cost = new_cost;
        sx.back_ptr = v;
        sx.open = true;
        sx.gen_set = gen.clone();
        let before = sx.col_set.bytes();
        if let Some(pc) = parent_col {
            // an intermediate vertex inherits its parent's set so later agents keep branching
            sx.col_set.add(&pc, nw);
        }
        let grown = sx.col_set.bytes() + sx.gen_set.bytes() - before;
        open.push(OpenItem { f: sx.cost + sx.h, h: sx.h, v: s });
        ctx.charge(grown + OPEN_ITEM_BYTES)
    }

    /// Adds `col` to v's collision set and, where that grew it, re-opens v and passes its set on
    /// to every explored predecessor.
    fn back_prop(&mut self, ctx: &mut Ctx, open: &mut BinaryHeap<OpenItem>, v: u32, col: &ColSet) -> Result<(), Fail> {
        if col.is_empty() {
            return Ok(());
        }
        let nw = self.nw;
        // (vertex, where its new collisions come from); v's come from `col`
        let mut stack: Vec<(u32, u32)> = vec![(v, NONE)];
        let mut steps = 0usize;
        while let Some((u, from)) = stack.pop() {
            steps += 1;
            if steps % 256 == 0 {
                ctx.check_time()?;
            }
            let mut set = std::mem::take(&mut self.verts[u as usize].col_set);
            let before = set.bytes();
            let changed = if from == NONE { set.add(col, nw) } else { set.add(&self.verts[from as usize].col_set, nw) };
            let grown = set.bytes() - before;
            let ux = &mut self.verts[u as usize];
            ux.col_set = set;
            if !changed {
                continue;
            }
            ctx.charge(grown)?;
            ux.closed = false;
            if !ux.open {
                ux.open = true;
                open.push(OpenItem { f: ux.cost + ux.h, h: ux.h, v: u });
                ctx.charge(OPEN_ITEM_BYTES)?;
            }
            for &p in &self.verts[u as usize].back_prop {
                stack.push((p, u));
            }
        }
        Ok(())
    }

    /// The standard coordinates of the path through vertex v (found by find_path).
    fn joint_path(&self, v: u32) -> Vec<Vec<Cell>> {
        let mut back = Vec::new();
        let mut u = v;
        loop {
            if self.verts[u as usize].k == 0 {
                back.push(self.key(u).to_vec());
            }
            let b = self.verts[u as usize].back_ptr;
            if b == u {
                break;
            }
            u = b;
        }
        back.reverse();
        let mut u = v;
        while self.verts[u as usize].forward != u {
            u = self.verts[u as usize].forward;
            if self.verts[u as usize].k == 0 {
                back.push(self.key(u).to_vec());
            }
        }
        back
    }
}

/// Vertex and swap conflicts of the joint move c -> t, as a collision set (local ids); with
/// `id_order`, also an agent following a higher-id agent (Conflicts::IdOrder).
fn collisions(ctx: &mut Ctx, c: &[Cell], t: &[Cell], nw: usize, id_order: bool) -> ColSet {
    let s = next_stamp(ctx);
    let mut col = ColSet::default();
    for (i, &ci) in c.iter().enumerate() {
        ctx.occ_old[ci as usize] = (s, i as u32);
    }
    for (i, &ti) in t.iter().enumerate() {
        let (st, j) = ctx.occ_new[ti as usize];
        if st == s {
            col.add(&ColSet::pair(nw, j as usize, i), nw);
        } else {
            ctx.occ_new[ti as usize] = (s, i as u32);
        }
        let (st, j) = ctx.occ_old[ti as usize];
        let j = j as usize;
        if st == s && j != i && (if id_order { i < j } else { t[j] == c[i] }) {
            col.add(&ColSet::pair(nw, j, i), nw);
        }
    }
    col
}

/// Rotations of three or more agents in the joint move c -> t (each moving into the cell the
/// next one leaves), as a collision set holding each cycle as one group.
fn rotations(ctx: &mut Ctx, c: &[Cell], t: &[Cell], nw: usize) -> ColSet {
    let s = next_stamp(ctx);
    for (i, &ci) in c.iter().enumerate() {
        ctx.occ_old[ci as usize] = (s, i as u32);
    }
    // the agent whose cell agent i moves into, if i moves and that cell was occupied
    let leader = |ctx: &Ctx, i: usize| -> Option<usize> {
        let (st, j) = ctx.occ_old[t[i] as usize];
        (t[i] != c[i] && st == s).then_some(j as usize)
    };
    let mut col = ColSet::default();
    let mut state: SmallVec<[u8; 128]> = smallvec::smallvec![0u8; c.len()]; // 0 new, 1 on this walk, 2 done
    let mut walk: SmallVec<[usize; 64]> = SmallVec::new();
    for i in 0..c.len() {
        walk.clear();
        let mut cur = Some(i);
        while let Some(a) = cur {
            if state[a] != 0 {
                break;
            }
            state[a] = 1;
            walk.push(a);
            cur = leader(ctx, a);
        }
        if let Some(a) = cur {
            if state[a] == 1 {
                let at = walk.iter().position(|&x| x == a).expect("a is on this walk");
                if walk.len() - at >= 3 {
                    let mut g: SmallVec<[u64; 4]> = smallvec::smallvec![0u64; nw];
                    for &x in &walk[at..] {
                        g[x / 64] |= 1 << (x % 64);
                    }
                    col.add(&ColSet::group(&g), nw);
                }
            }
        }
        for &x in &walk {
            state[x] = 2;
        }
    }
    col
}

fn next_stamp(ctx: &mut Ctx) -> u32 {
    ctx.stamp = ctx.stamp.wrapping_add(1);
    if ctx.stamp == 0 {
        ctx.occ_new.iter_mut().for_each(|x| *x = (0, 0));
        ctx.occ_old.iter_mut().for_each(|x| *x = (0, 0));
        ctx.stamp = 1;
    }
    ctx.stamp
}

pub struct Outcome {
    pub result: Result<Vec<Vec<Cell>>, Fail>, // joint path: one standard coordinate per step
    pub expanded: u64,
    pub peak_bytes: usize,
}

/// Plans all agents from `starts` to the problem's goals.
pub fn plan(prob: &Problem, starts: &[Cell], eps: f64, deadline: Instant, mem_cap: usize) -> Outcome {
    let n = starts.len();
    let mut ctx = Ctx {
        deadline,
        mem: 0,
        peak: 0,
        mem_cap,
        expanded: 0,
        eps,
        subplanners: Vec::new(),
        index: HashMap::new(),
        stamp: 0,
        occ_new: vec![(0, 0); prob.grid.cells()],
        occ_old: vec![(0, 0); prob.grid.cells()],
    };
    let unreachable = (0..n).any(|a| prob.dist[a][starts[a] as usize] < 0);
    let mut top = Planner::new((0..n).collect(), prob);
    let result = if unreachable {
        Err(Fail::NoSolution)
    } else {
        top.find_path(&mut ctx, prob, starts).map(|v| top.joint_path(v))
    };
    // PICO_MSTAR_DEBUG=1: how late the search stopped and where its vertices went (tuning aid)
    if std::env::var_os("PICO_MSTAR_DEBUG").is_some() {
        let now = Instant::now();
        eprintln!("plan end: {:?} after deadline ({} top vertices, {} sub-planners)",
            now.checked_duration_since(deadline), top.verts.len(), ctx.subplanners.len());
        let mut sizes: Vec<(usize, usize)> = ctx.subplanners.iter().flatten().map(|p| (p.verts.len(), p.n)).collect();
        sizes.sort();
        eprintln!("largest sub-planners (vertices, agents): {:?}", &sizes[sizes.len().saturating_sub(8)..]);
    }
    let out = Outcome { result, expanded: ctx.expanded, peak_bytes: ctx.peak };
    // Freeing millions of vertices takes a while; do it off the caller's clock.
    if ctx.peak > 1 << 20 {
        std::thread::spawn(move || drop((top, ctx)));
    }
    out
}
