//! A frame's exact sums while it is merged, kept tile by tile, each tile shared.
//!
//! A checkpoint must take a consistent copy of every frame being merged (the film and the
//! bitset of the units it holds) under the state's lock; a whole film is 96 bytes a pixel,
//! 768 MiB for a 4096x2048 frame, too much to copy while every RPC waits. Here a checkpoint shares
//! the tiles instead ([`Sums::clone`] copies one pointer a tile), and a merge into a tile
//! that a checkpoint still holds copies that tile alone (`Arc::make_mut`): the lock is held
//! for at most one tile's copy per merge, whatever the frame's size. A tile is allocated
//! when its first result comes, so opening or resetting a frame allocates nothing either.
//! The whole film is put together only off the lock: when the store writes it
//! ([`Sums::rows`]) and when the frame is written ([`Sums::to_film`]).
//!
//! The sums are the same integers whichever way they are kept, so nothing here can change
//! a pixel: [`Sums::to_film`] of tiles merged in any order is the film merged whole.

use crate::job::Layout;
use rackfocus_core::film::{Aovs, Film};
use rackfocus_core::PixelSums;
use std::sync::Arc;

/// A frame rectangle's sums as one film per tile of its layout, in the layout's tile order
/// (row by row). A tile nothing was merged into yet has no film: it is zero, and opening or
/// resetting a frame allocates nothing under the lock.
#[derive(Clone, Debug, Default)]
pub struct Sums {
    rect: (u32, u32, u32, u32),
    tile: u32,
    tiles_x: u32,
    aovs: Aovs,
    tiles: Vec<Option<Arc<Film>>>,
    /// One tile's row of zeros, pixels and auxiliary sums, read for a tile with no film.
    zeros: Arc<(Vec<PixelSums>, Vec<i128>)>,
}

impl Sums {
    /// Zero sums for the layout's rectangle.
    pub fn new(layout: &Layout, aovs: Aovs) -> Sums {
        Sums::zero(layout.rect, layout.tile, aovs)
    }

    fn zero(rect: (u32, u32, u32, u32), tile: u32, aovs: Aovs) -> Sums {
        let (_, _, w, h) = rect;
        let tile = tile.max(1);
        let (tiles_x, tiles_y) = (w.div_ceil(tile), h.div_ceil(tile));
        let row = tile.min(w) as usize;
        Sums {
            rect,
            tile,
            tiles_x,
            aovs,
            tiles: vec![None; tiles_x as usize * tiles_y as usize],
            zeros: Arc::new((
                vec![PixelSums::default(); row],
                vec![0; row * aovs.channels()],
            )),
        }
    }

    /// Tile `t`'s rectangle in frame pixels: x0, y0, width, height.
    fn tile_rect(&self, t: usize) -> (u32, u32, u32, u32) {
        let (x, y, w, h) = self.rect;
        let (tx, ty) = (t as u32 % self.tiles_x, t as u32 / self.tiles_x);
        let (x0, y0) = (tx * self.tile, ty * self.tile);
        (x + x0, y + y0, self.tile.min(w - x0), self.tile.min(h - y0))
    }

    /// Tile `t`'s film, allocated (zero) if it has none, copied first if a checkpoint
    /// still shares it.
    fn tile_mut(&mut self, t: usize) -> &mut Film {
        let (x, y, w, h) = self.tile_rect(t);
        let aovs = self.aovs;
        let tile = self.tiles[t].get_or_insert_with(|| Arc::new(Film::new(x, y, w, h, aovs)));
        Arc::make_mut(tile)
    }

    /// The sums of a whole film (as the store reads it back, or the writer gives it back),
    /// cut into tiles of `tile` pixels.
    pub fn from_film(film: &Film, tile: u32) -> Sums {
        let rect = (film.x0, film.y0, film.width, film.height);
        let mut s = Sums::zero(rect, tile, film.aovs);
        let nc = film.aovs.channels();
        for i in 0..s.tiles.len() {
            let t = s.tile_mut(i);
            let w = t.width as usize;
            for row in 0..t.height as usize {
                let src = (t.y0 - film.y0) as usize + row;
                let src = src * film.width as usize + (t.x0 - film.x0) as usize;
                t.pixels[row * w..(row + 1) * w].copy_from_slice(&film.pixels[src..src + w]);
                t.aov_sums[row * w * nc..(row + 1) * w * nc]
                    .copy_from_slice(&film.aov_sums[src * nc..(src + w) * nc]);
            }
        }
        s
    }

    /// Adds a result's sums, which lie inside tile `tile` (the unit's index modulo the
    /// layout's tiles).
    pub fn add(&mut self, tile: u64, film: &Film) {
        self.tile_mut(tile as usize).merge(film);
    }

    /// Zero sums again (a frame reset), keeping the shape.
    pub fn clear(&mut self) {
        self.tiles.iter_mut().for_each(|t| *t = None);
    }

    /// The tiles' size in pixels.
    pub fn tile(&self) -> u32 {
        self.tile
    }

    pub fn width(&self) -> u32 {
        self.rect.2
    }

    pub fn height(&self) -> u32 {
        self.rect.3
    }

    pub fn aovs(&self) -> Aovs {
        self.aovs
    }

    /// The sums of the pixel at `(x, y)` of the rectangle (0-based within it).
    pub fn pixel(&self, x: u32, y: u32) -> &PixelSums {
        match &self.tiles[((y / self.tile) * self.tiles_x + x / self.tile) as usize] {
            Some(t) => &t.pixels[((y % self.tile) * t.width + x % self.tile) as usize],
            None => &self.zeros.0[0],
        }
    }

    /// Samples summed over every pixel.
    pub fn samples(&self) -> u64 {
        self.tiles
            .iter()
            .flatten()
            .flat_map(|t| t.pixels.iter())
            .map(|p| p.count)
            .sum()
    }

    /// The rectangle's pixels in row-major order, as runs of one tile's row: each run's
    /// pixel sums and their auxiliary sums (`aovs().channels()` a pixel).
    pub fn rows(&self) -> impl Iterator<Item = (&[PixelSums], &[i128])> + '_ {
        let nc = self.aovs.channels();
        (0..self.rect.3).flat_map(move |y| {
            let (ty, row) = (y / self.tile, (y % self.tile) as usize);
            (0..self.tiles_x).map(move |tx| {
                let t = (ty * self.tiles_x + tx) as usize;
                let w = self.tile_rect(t).2 as usize;
                match &self.tiles[t] {
                    Some(t) => (
                        &t.pixels[row * w..(row + 1) * w],
                        &t.aov_sums[row * w * nc..(row + 1) * w * nc],
                    ),
                    None => (&self.zeros.0[..w], &self.zeros.1[..w * nc]),
                }
            })
        })
    }

    /// The whole film, put together (a copy of every tile).
    pub fn to_film(&self) -> Film {
        let (x, y, w, h) = self.rect;
        let mut film = Film::new(x, y, w, h, self.aovs);
        for t in self.tiles.iter().flatten() {
            film.merge(t);
        }
        film
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: Aovs = Aovs {
        depth: true,
        normal: true,
        albedo: true,
        xyz: false,
    };

    fn layout() -> Layout {
        Layout {
            rect: (3, 2, 70, 45),
            tile: 16,
            spp: 4,
            samples_per_unit: 4,
            min_spp: 0,
        }
    }

    /// A film of the layout's rectangle with a different value in every pixel and channel.
    fn numbered(l: &Layout, aovs: Aovs) -> Film {
        let (x, y, w, h) = l.rect;
        let mut f = Film::new(x, y, w, h, aovs);
        for (i, p) in f.pixels.iter_mut().enumerate() {
            let i = i as u64;
            p.count = 1 + i % 7;
            p.sum = [i * 977, i * 13 + 1, 7 * i];
            p.sum_sq = [i as u128 * 3, 1, 2];
        }
        for (i, a) in f.aov_sums.iter_mut().enumerate() {
            *a = i as i128 * 31 - 500;
        }
        f
    }

    /// What [`Sums::rows`] reads, one after the other, with what [`Sums::pixel`] reads.
    fn rows(s: &Sums) -> (Vec<PixelSums>, Vec<i128>) {
        let (mut px, mut aov) = (Vec::new(), Vec::new());
        for (p, a) in s.rows() {
            px.extend_from_slice(p);
            aov.extend_from_slice(a);
        }
        let w = s.width();
        for (i, p) in px.iter().enumerate() {
            assert_eq!(s.pixel(i as u32 % w, i as u32 / w), p);
        }
        (px, aov)
    }

    #[test]
    fn a_film_cut_into_tiles_and_put_together_is_the_same_film() {
        let l = layout();
        for aovs in [Aovs::default(), ALL] {
            let film = numbered(&l, aovs);
            let s = Sums::from_film(&film, l.tile);
            assert_eq!(s.to_film(), film);
            assert_eq!(
                s.samples(),
                film.pixels.iter().map(|p| p.count).sum::<u64>()
            );
            let (_, _, w, h) = l.rect;
            for y in 0..h {
                for x in 0..w {
                    assert_eq!(s.pixel(x, y), &film.pixels[(y * w + x) as usize]);
                }
            }
            assert_eq!(rows(&s), (film.pixels.clone(), film.aov_sums.clone()));
        }
    }

    /// Results merged tile by tile, in any order, with a checkpoint's share taken midway:
    /// the sums are the film merged whole, and the share keeps what it saw.
    #[test]
    fn merges_after_a_share_leave_the_share_as_it_was() {
        let l = layout();
        let aovs = ALL;
        let tiles = l.tiles();
        let unit = |i: u64| {
            let r = l.unit(i);
            let mut f = Film::new(r.x0, r.y0, r.width, r.height, aovs);
            for (k, p) in f.pixels.iter_mut().enumerate() {
                p.count = 2;
                p.sum = [i + k as u64, 3, i * 5];
            }
            f.aov_sums.iter_mut().for_each(|a| *a = i as i128 - 9);
            f
        };
        let (x, y, w, h) = l.rect;
        let mut whole = Film::new(x, y, w, h, aovs);
        let mut s = Sums::new(&l, aovs);
        // Each tile twice, in a scrambled order (7 is prime to the 15 tiles); the share is
        // taken when half the tiles have had one result.
        assert_eq!(tiles, 15);
        let order: Vec<u64> = (0..2 * tiles).map(|i| (i * 7) % tiles).collect();
        let mut share = None;
        for (n, &i) in order.iter().enumerate() {
            if n == tiles as usize / 2 {
                share = Some((s.clone(), whole.clone()));
            }
            s.add(i % tiles, &unit(i));
            whole.merge(&unit(i));
        }
        assert_eq!(s.to_film(), whole);
        let (share, then) = share.unwrap();
        assert_eq!(share.to_film(), then, "a share does not see later merges");
        assert!(
            share.tiles.iter().any(Option::is_none),
            "some tiles were still zero"
        );
        assert_eq!(rows(&share), (then.pixels.clone(), then.aov_sums.clone()));
        assert_eq!(rows(&s), (whole.pixels.clone(), whole.aov_sums.clone()));
        s.clear();
        assert_eq!(s.to_film(), Film::new(x, y, w, h, aovs));
        assert_eq!(share.to_film(), then);
    }
}
