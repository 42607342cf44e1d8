//! Arrays shared between versions of a tree: fixed-size chunks behind
//! `Arc`s. Cloning one costs a pointer per chunk; a write copies only its
//! own chunk, and only the first time after a clone. A repaired tree thus
//! shares every chunk it did not touch with the tree it came from, which
//! robots may still be following: on a warehouse library (millions of
//! nodes) a repair that changes a few thousand entries copies a few
//! hundred kilobytes, not the whole array.
//!
//! Persistent-vector crates (`im`, `rpds`) do this with trees of nodes and
//! O(log n) reads; a tree's arrays have a fixed length and are read in
//! Dijkstra's inner loop, so one level of fixed chunks is all that is
//! needed.

use std::sync::Arc;

/// log₂ of the entries per chunk.
const SHIFT: usize = 12;
const MASK: usize = (1 << SHIFT) - 1;

/// A fixed-length array in copy-on-write chunks of 4096 entries.
#[derive(Clone)]
pub(crate) struct Chunked<T> {
    chunks: Vec<Arc<[T]>>,
    len: usize,
}

impl<T: Copy> Chunked<T> {
    /// The entries of `values`, in order.
    #[cfg(test)]
    pub(crate) fn from_slice(values: &[T]) -> Chunked<T> {
        Chunked {
            chunks: values.chunks(1 << SHIFT).map(Arc::from).collect(),
            len: values.len(),
        }
    }

    /// `len` entries of `value`.
    pub(crate) fn filled(len: usize, value: T) -> Chunked<T> {
        let chunk = |n: usize| Arc::from(vec![value; n]);
        let full = len >> SHIFT;
        let mut chunks: Vec<Arc<[T]>> = (0..full).map(|_| chunk(1 << SHIFT)).collect();
        if len & MASK > 0 {
            chunks.push(chunk(len & MASK));
        }
        Chunked { chunks, len }
    }

    /// Number of entries.
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Entry `i`.
    #[inline]
    pub(crate) fn get(&self, i: usize) -> T {
        self.chunks[i >> SHIFT][i & MASK]
    }

    /// Set entry `i`, copying its chunk first if another array shares it.
    #[inline]
    pub(crate) fn set(&mut self, i: usize, value: T) {
        let chunk = &mut self.chunks[i >> SHIFT];
        if Arc::get_mut(chunk).is_none() {
            *chunk = Arc::from(&chunk[..]);
        }
        Arc::get_mut(chunk).expect("a chunk just copied has one owner")[i & MASK] = value;
    }

    /// Chunks held by this array and not by `other`: what a write since a
    /// clone has copied.
    #[cfg(test)]
    pub(crate) fn unshared_with(&self, other: &Chunked<T>) -> usize {
        self.chunks
            .iter()
            .zip(&other.chunks)
            .filter(|(a, b)| !Arc::ptr_eq(a, b))
            .count()
    }
}

impl<T: Copy + std::fmt::Debug> std::fmt::Debug for Chunked<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Chunked")
            .field("len", &self.len)
            .field("chunks", &self.chunks.len())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_after_a_clone_copies_its_chunk_and_leaves_the_original() {
        let values: Vec<u32> = (0..10_000).collect();
        let a = Chunked::from_slice(&values);
        let mut b = a.clone();
        b.set(5000, 7);
        b.set(5001, 8);
        assert_eq!((a.get(5000), b.get(5000), b.get(5001)), (5000, 7, 8));
        assert_eq!(b.unshared_with(&a), 1, "only the chunk written is copied");
        assert!((0..10_000).all(|i| a.get(i) == i as u32));
        assert_eq!((0..10_000).filter(|&i| b.get(i) != i as u32).count(), 2);
        assert_eq!(b.len(), 10_000);
    }

    #[test]
    fn filled_has_its_length_in_chunks_like_a_slice_of_it() {
        for len in [0, 1, 4095, 4096, 4097, 10_000] {
            let filled = Chunked::filled(len, 7u32);
            let sliced = Chunked::from_slice(&vec![7u32; len]);
            assert_eq!(filled.len(), len);
            assert_eq!(filled.chunks.len(), sliced.chunks.len(), "{len}");
            assert!((0..len).all(|i| filled.get(i) == 7), "{len}");
        }
    }
}
