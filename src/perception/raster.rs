//! Helpers for work on the image grid: one union-find over pixel or cluster indices, shared by
//! clustering (pixels), the gap stage (clusters into groups) and the planar mesh (triangle
//! components); and the two-thread split the passes over large clouds use.

/// Runs `here` on this thread and `there` on a second one, and returns both results; a panic
/// on the second thread is resumed on this one.
pub fn on_two_threads<A, B: Send>(
    here: impl FnOnce() -> A,
    there: impl FnOnce() -> B + Send,
) -> (A, B) {
    std::thread::scope(|sc| {
        let h = sc.spawn(there);
        let a = here();
        (a, h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
    })
}

/// Disjoint sets over `0..n`, with path halving; a union keeps the smaller root, so every set's
/// root is its smallest member and the sets' labels do not depend on the order of the unions.
#[derive(Debug, Clone)]
pub struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    /// `n` singletons.
    pub fn new(n: usize) -> UnionFind {
        UnionFind {
            parent: (0..n as u32).collect(),
        }
    }

    /// The root of `x`'s set.
    #[inline]
    pub fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let p = self.parent[x as usize];
            self.parent[x as usize] = self.parent[p as usize];
            x = p;
        }
        x
    }

    /// Joins the sets of `a` and `b`; true when they were apart.
    #[inline]
    pub fn union(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        self.parent[hi as usize] = lo;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_set_is_rooted_at_its_smallest_member_whatever_the_order() {
        let pairs = [(5, 3), (7, 5), (1, 2), (9, 7), (2, 8)];
        for rev in [false, true] {
            let mut uf = UnionFind::new(10);
            let mut order = pairs.to_vec();
            if rev {
                order.reverse();
            }
            for (a, b) in order {
                assert!(uf.union(a, b));
            }
            assert!(!uf.union(9, 3));
            let roots: Vec<u32> = (0..10).map(|x| uf.find(x)).collect();
            assert_eq!(roots, [0, 1, 1, 3, 4, 3, 6, 3, 1, 3]);
        }
    }
}
