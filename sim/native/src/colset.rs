//! Collision sets for rM*: a set of disjoint groups of agents (planner-local ids), each group a
//! bitset of `nw` 64-bit words. All groups of one set live in one flat Vec so an empty set
//! costs no allocation and a copy costs one.

#[derive(Clone, Default, Debug, PartialEq, Eq)]
pub struct ColSet {
    words: Vec<u64>,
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

    pub fn bytes(&self) -> usize {
        self.words.capacity() * 8
    }

    /// The set holding the one group {a, b}.
    pub fn pair(nw: usize, a: usize, b: usize) -> ColSet {
        let mut words = vec![0u64; nw];
        words[a / 64] |= 1 << (a % 64);
        words[b / 64] |= 1 << (b % 64);
        ColSet { words }
    }

    /// True when the set is the single group of all `n` agents (plain OD over everyone).
    pub fn is_full(&self, nw: usize, n: usize) -> bool {
        self.n_groups(nw) == 1 && count(&self.words) == n
    }

    /// Adds the groups of `other` to `self`, merging overlapping groups so they stay disjoint.
    /// Returns true if `self` changed.
    pub fn add(&mut self, other: &ColSet, nw: usize) -> bool {
        let mut changed = false;
        let mut merged = vec![0u64; nw];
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
        let mut out = ColSet::default();
        let mut used = vec![false; col.n_groups(nw)];
        for g in gen.groups(nw) {
            let mut inside = Vec::new();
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
pub fn members(g: &[u64]) -> Vec<usize> {
    let mut out = Vec::new();
    for (wi, &w) in g.iter().enumerate() {
        let mut w = w;
        while w != 0 {
            out.push(wi * 64 + w.trailing_zeros() as usize);
            w &= w - 1;
        }
    }
    out
}
