//! Helpers for work on the image grid: one union-find over pixel or cluster indices, shared by
//! clustering (pixels), the gap stage (clusters into groups) and the planar mesh (triangle
//! components); pixel boxes and image indices; and the two-thread split the passes over large
//! clouds use.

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
    pub fn find(&mut self, x: u32) -> u32 {
        self.whole().find(x)
    }

    /// Joins the sets of `a` and `b`; true when they were apart.
    #[inline]
    pub fn union(&mut self, a: u32, b: u32) -> bool {
        self.whole().union(a, b)
    }

    /// The whole forest as one part (for [`UnionFindPart::union_root`]).
    #[inline]
    pub fn whole(&mut self) -> UnionFindPart<'_> {
        UnionFindPart {
            parent: &mut self.parent,
            base: 0,
        }
    }

    /// The forest split at `k` into the parts over `0..k` and `k..n`, to be joined within each
    /// on its own thread; sets that span both are joined afterwards through the whole forest.
    pub fn split_at(&mut self, k: usize) -> (UnionFindPart<'_>, UnionFindPart<'_>) {
        let (a, b) = self.parent.split_at_mut(k);
        (
            UnionFindPart { parent: a, base: 0 },
            UnionFindPart {
                parent: b,
                base: k as u32,
            },
        )
    }
}

/// The part of a [`UnionFind`] over `base..base + len`, whose sets stay within it
/// ([`UnionFind::split_at`]).
#[derive(Debug)]
pub struct UnionFindPart<'a> {
    parent: &'a mut [u32],
    base: u32,
}

impl UnionFindPart<'_> {
    /// The root of `x`'s set (`x` in the part).
    #[inline]
    pub fn find(&mut self, mut x: u32) -> u32 {
        let b = self.base;
        while self.parent[(x - b) as usize] != x {
            let p = self.parent[(x - b) as usize];
            self.parent[(x - b) as usize] = self.parent[(p - b) as usize];
            x = p;
        }
        x
    }

    /// Joins the sets of `a` and `b` (both in the part); true when they were apart.
    #[inline]
    pub fn union(&mut self, a: u32, b: u32) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        self.link(ra, rb);
        true
    }

    /// Joins the set whose root is `ra` with the set of `b` (both in the part), and returns
    /// the root of the joined set: for joining one member to many, its root found once.
    #[inline]
    pub fn union_root(&mut self, ra: u32, b: u32) -> u32 {
        let rb = self.find(b);
        if ra == rb { ra } else { self.link(ra, rb) }
    }

    /// Joins two roots under the smaller, which is returned.
    #[inline]
    fn link(&mut self, ra: u32, rb: u32) -> u32 {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        self.parent[(hi - self.base) as usize] = lo;
        lo
    }
}

/// The column and row of image index `i` in an image `width` pixels wide.
#[inline]
pub fn pixel_uv(i: usize, width: usize) -> (usize, usize) {
    (i % width, i / width)
}

/// An inclusive box of pixels: columns `u0..=u1`, rows `v0..=v1` (written as
/// `[u0, v0, u1, v1]` in the JSON).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(into = "[usize; 4]")]
pub struct PixelBox {
    pub u0: usize,
    pub v0: usize,
    pub u1: usize,
    pub v1: usize,
}

impl From<PixelBox> for [usize; 4] {
    fn from(b: PixelBox) -> [usize; 4] {
        [b.u0, b.v0, b.u1, b.v1]
    }
}

impl From<[usize; 4]> for PixelBox {
    fn from([u0, v0, u1, v1]: [usize; 4]) -> PixelBox {
        PixelBox { u0, v0, u1, v1 }
    }
}

impl PartialEq<[usize; 4]> for PixelBox {
    fn eq(&self, other: &[usize; 4]) -> bool {
        <[usize; 4]>::from(*self) == *other
    }
}

impl PixelBox {
    /// The box of no pixel: growing it by a pixel gives that pixel's box.
    pub const EMPTY: PixelBox = PixelBox {
        u0: usize::MAX,
        v0: usize::MAX,
        u1: 0,
        v1: 0,
    };

    /// The box of one pixel.
    pub fn pixel(u: usize, v: usize) -> PixelBox {
        PixelBox {
            u0: u,
            v0: v,
            u1: u,
            v1: v,
        }
    }

    /// The box grown to take in pixel (u, v).
    #[inline]
    pub fn include(&mut self, u: usize, v: usize) {
        *self = self.union(PixelBox::pixel(u, v));
    }

    /// The smallest box holding both.
    pub fn union(self, o: PixelBox) -> PixelBox {
        PixelBox {
            u0: self.u0.min(o.u0),
            v0: self.v0.min(o.v0),
            u1: self.u1.max(o.u1),
            v1: self.v1.max(o.v1),
        }
    }

    /// The box grown by `pad` pixels on every side, within a `width` x `height` image.
    pub fn grown(self, pad: usize, width: usize, height: usize) -> PixelBox {
        PixelBox {
            u0: self.u0.saturating_sub(pad),
            v0: self.v0.saturating_sub(pad),
            u1: (self.u1 + pad).min(width - 1),
            v1: (self.v1 + pad).min(height - 1),
        }
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.u1 - self.u0 + 1
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.v1 - self.v0 + 1
    }

    /// Pixels.
    pub fn area(&self) -> usize {
        self.width() * self.height()
    }

    pub fn contains(&self, u: usize, v: usize) -> bool {
        u >= self.u0 && u <= self.u1 && v >= self.v0 && v <= self.v1
    }

    /// The row-major index of pixel (u, v) inside the box (which must hold it).
    #[inline]
    pub fn local(&self, u: usize, v: usize) -> usize {
        (v - self.v0) * self.width() + u - self.u0
    }
}

/// A rectangle of the image worked in; local indices are row-major in it.
#[derive(Debug, Clone, Copy)]
pub struct Window {
    pub u0: usize,
    pub v0: usize,
    pub width: usize,
    pub height: usize,
    pub image_width: usize,
}

impl Window {
    /// The boxes' union grown by `pad` pixels, within the image.
    pub fn around(
        boxes: impl Iterator<Item = PixelBox>,
        pad: usize,
        image_width: usize,
        image_height: usize,
    ) -> Self {
        let b = boxes
            .map(|p| p.grown(pad, image_width, image_height))
            .fold(PixelBox::EMPTY, PixelBox::union);
        Window {
            u0: b.u0,
            v0: b.v0,
            width: b.width(),
            height: b.height(),
            image_width,
        }
    }

    /// The window as a pixel box.
    pub fn bounds(&self) -> PixelBox {
        PixelBox {
            u0: self.u0,
            v0: self.v0,
            u1: self.u0 + self.width - 1,
            v1: self.v0 + self.height - 1,
        }
    }

    /// Pixels.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// The image index of local index `l`.
    #[inline]
    pub fn global(&self, l: usize) -> usize {
        (self.v0 + l / self.width) * self.image_width + self.u0 + l % self.width
    }

    /// The local index one step `d` from `l`, when it is inside the window.
    #[inline]
    pub fn step(&self, l: usize, d: (isize, isize)) -> Option<usize> {
        let (u, v) = (
            (l % self.width) as isize + d.0,
            (l / self.width) as isize + d.1,
        );
        (u >= 0 && v >= 0 && u < self.width as isize && v < self.height as isize)
            .then(|| v as usize * self.width + u as usize)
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

    #[test]
    fn pixel_boxes_grow_within_the_image_and_windows_index_inside_them() {
        let mut b = PixelBox::EMPTY;
        b.include(5, 2);
        b.include(3, 4);
        assert_eq!(b, [3, 2, 5, 4]);
        assert_eq!((b.width(), b.height(), b.area()), (3, 3, 9));
        assert_eq!(b.local(4, 3), 4);
        assert!(b.contains(5, 4) && !b.contains(6, 4));
        assert_eq!(serde_json::to_string(&b).unwrap(), "[3,2,5,4]");
        // Grown by 4 in a 8 x 6 image: clamped at both edges.
        assert_eq!(b.grown(4, 8, 6), [0, 0, 7, 5]);
        let w = Window::around([b, PixelBox::pixel(7, 0)].into_iter(), 1, 8, 6);
        assert_eq!(w.bounds(), [2, 0, 7, 5]);
        assert_eq!(w.pixels(), 36);
        // Local index 7 is the second row's second pixel: image (3, 1).
        assert_eq!(pixel_uv(w.global(7), 8), (3, 1));
        assert_eq!(w.step(7, (-1, 0)), Some(6));
        assert_eq!(w.step(6, (-1, 0)), None);
    }
}
