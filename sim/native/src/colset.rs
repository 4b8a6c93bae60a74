//! Collision sets for rM*: a set of disjoint groups of agents (planner-local ids), each group a
//! bitset of `nw` 64-bit words. All groups of one set live in one flat small vector: up to two
//! words inline (two groups of a planner with <= 64 agents) cost no allocation.

use smallvec::{smallvec, SmallVec};

pub type Words = SmallVec<[u64; 2]>;

#[derive(Clone, Default, Debug, PartialEq, Eq)]
pub struct ColSet {
    words: Words,
}

impl ColSet {
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    pub fn groups(&self, nw: usize) -> std::slice::ChunksExact<'_, u64> {
        self.words.chunks_exact(nw)
    }

    pub fn n_groups(&self, nw: usize) -> usize {
        self.words.len() / nw
    }

    /// Heap bytes held (0 while inline).
    pub fn bytes(&self) -> usize {
        if self.words.spilled() {
            self.words.capacity() * 8
        } else {
            0
        }
    }

    /// The set holding the one group {a, b}.
    pub fn pair(nw: usize, a: usize, b: usize) -> ColSet {
        let mut words: Words = smallvec![0u64; nw];
        words[a / 64] |= 1 << (a % 64);
        words[b / 64] |= 1 << (b % 64);
        ColSet { words }
    }

    /// The set holding one group given as bitset words.
    pub fn group(g: &[u64]) -> ColSet {
        ColSet { words: SmallVec::from_slice(g) }
    }

    /// True when the set is the single group of all `n` agents (plain OD over everyone).
    pub fn is_full(&self, nw: usize, n: usize) -> bool {
        self.n_groups(nw) == 1 && count(&self.words) == n
    }

    /// Adds the groups of `other` to `self`, merging overlapping groups so they stay disjoint.
    /// Returns true if `self` changed.
    pub fn add(&mut self, other: &ColSet, nw: usize) -> bool {
        if other.is_empty() {
            return false;
        }
        if self.is_empty() {
            self.words.extend_from_slice(&other.words);
            return true;
        }
        let mut changed = false;
        let mut merged: SmallVec<[u64; 4]> = smallvec![0u64; nw];
        for g in other.groups(nw) {
            merged.copy_from_slice(g);
            loop {
                let hit = self.groups(nw).position(|e| !disjoint(e, &merged));
                match hit {
                    None => {
                        self.words.extend_from_slice(&merged);
                        changed = true;
                        break;
                    }
                    Some(i) => {
                        let e = &self.words[i * nw..(i + 1) * nw];
                        if superset(e, &merged) {
                            break;
                        }
                        for (m, x) in merged.iter_mut().zip(e) {
                            *m |= x;
                        }
                        self.remove_group(i, nw);
                        changed = true;
                    }
                }
            }
        }
        changed
    }

    fn remove_group(&mut self, i: usize, nw: usize) {
        let last = self.n_groups(nw) - 1;
        if i != last {
            let (head, tail) = self.words.split_at_mut(last * nw);
            head[i * nw..(i + 1) * nw].copy_from_slice(&tail[..nw]);
        }
        self.words.truncate(last * nw);
    }

    /// The set used to expand a vertex (Wagner's col_set_to_expand): groups of the generating
    /// set `gen` (what the predecessor's expansion already solved with a cached sub-planner) are
    /// kept when every group of `col` they touch lies inside them; the remaining `col` groups are
    /// used as they are.
    pub fn to_expand(col: &ColSet, gen: &ColSet, nw: usize) -> ColSet {
        if gen.is_empty() || col == gen {
            return col.clone();
        }
        let mut out = ColSet::default();
        let mut used: SmallVec<[bool; 16]> = smallvec![false; col.n_groups(nw)];
        for g in gen.groups(nw) {
            let mut inside: SmallVec<[usize; 16]> = SmallVec::new();
            let mut valid = true;
            for (i, c) in col.groups(nw).enumerate() {
                if used[i] {
                    continue;
                }
                if superset(g, c) {
                    inside.push(i);
                } else if !disjoint(g, c) {
                    valid = false;
                    break;
                }
            }
            if valid {
                for i in inside {
                    used[i] = true;
                }
                out.words.extend_from_slice(g);
            }
        }
        for (i, c) in col.groups(nw).enumerate() {
            if !used[i] {
                out.words.extend_from_slice(c);
            }
        }
        out
    }
}

pub fn disjoint(a: &[u64], b: &[u64]) -> bool {
    a.iter().zip(b).all(|(x, y)| x & y == 0)
}

/// a contains b.
pub fn superset(a: &[u64], b: &[u64]) -> bool {
    a.iter().zip(b).all(|(x, y)| y & !x == 0)
}

pub fn count(a: &[u64]) -> usize {
    a.iter().map(|x| x.count_ones() as usize).sum()
}

/// The member ids of one group, ascending.
pub fn members(g: &[u64]) -> SmallVec<[usize; 16]> {
    let mut out = SmallVec::new();
    for (wi, &w) in g.iter().enumerate() {
        let mut w = w;
        while w != 0 {
            out.push(wi * 64 + w.trailing_zeros() as usize);
            w &= w - 1;
        }
    }
    out
}
