//! Where an ERT model's leaf increments live in memory.
//!
//! A fit reads one leaf (2n floats, 544 bytes for 68 points) from each of the 7,500 trees of
//! dlib's 68-point model, chosen by the image, out of 65 MB of leaves: a read pattern with no
//! locality across trees. With 4 KiB pages nearly every leaf is on a page the TLB does not hold
//! (a second-level TLB of about 2,000 entries covers 8 MB), so each leaf pays a page walk before
//! its cache lines can even be requested, and a software prefetch that misses the TLB is
//! dropped or stalls. Backing the leaves with 2 MiB pages (Linux transparent huge pages) puts
//! a whole cascade's leaves under two or three TLB entries. Measured on this machine (AMD EPYC,
//! 32 MB L3), the leaf additions of a 15×500-tree fit took about half the time with huge pages.
//!
//! The values and their order are unchanged, so fits stay bit-identical; only the placement
//! differs. The allocation is aligned to 2 MiB, and only its whole 2 MiB chunks are marked for
//! huge pages, so the tail costs no more resident memory than its values.

use std::alloc::{self, Layout};
use std::ops::Deref;
use std::ptr::NonNull;

/// The huge-page size of x86-64 and AArch64 Linux with 4 KiB base pages.
const HUGE_PAGE_BYTES: usize = 2 << 20;

/// An immutable `[f32]` whose storage is aligned to, and where the kernel allows backed by,
/// 2 MiB pages (tables smaller than one such page are an ordinary allocation).
pub(super) struct LeafTable {
    storage: Storage,
}

enum Storage {
    Small(Box<[f32]>),
    /// `len` floats at `ptr`, allocated with `layout`.
    Aligned {
        ptr: NonNull<f32>,
        len: usize,
        layout: Layout,
    },
}

// SAFETY: the table owns its allocation exclusively and never mutates it after construction,
// so sharing references across threads or moving it to another thread is as safe as for a
// `Box<[f32]>`.
unsafe impl Send for LeafTable {}
// SAFETY: as above; `&LeafTable` only gives out `&[f32]`.
unsafe impl Sync for LeafTable {}

impl LeafTable {
    pub(super) fn new(values: Vec<f32>) -> Self {
        let bytes = values.len() * std::mem::size_of::<f32>();
        let Ok(layout) = Layout::from_size_align(bytes, HUGE_PAGE_BYTES) else {
            return Self::small(values);
        };
        if bytes < HUGE_PAGE_BYTES {
            return Self::small(values);
        }
        // SAFETY: `layout` has a non-zero size (checked above).
        let raw = unsafe { alloc::alloc(layout) }.cast::<f32>();
        let Some(ptr) = NonNull::new(raw) else {
            // Out of memory for the aligned copy: the values themselves are still valid.
            return Self::small(values);
        };
        advise_huge_pages(ptr.as_ptr().cast(), bytes - bytes % HUGE_PAGE_BYTES);
        // SAFETY: the destination was just allocated for `values.len()` floats and cannot
        // overlap the source; the pages are first touched here, after the advice.
        unsafe { std::ptr::copy_nonoverlapping(values.as_ptr(), ptr.as_ptr(), values.len()) };
        Self {
            storage: Storage::Aligned {
                ptr,
                len: values.len(),
                layout,
            },
        }
    }

    fn small(values: Vec<f32>) -> Self {
        Self {
            storage: Storage::Small(values.into_boxed_slice()),
        }
    }
}

/// Asks the kernel to back `[start, start + bytes)` with huge pages. A hint: when transparent
/// huge pages are off, or no huge page is free, the memory simply stays in small pages.
#[cfg(target_os = "linux")]
fn advise_huge_pages(start: *mut libc::c_void, bytes: usize) {
    if bytes == 0 {
        return;
    }
    // SAFETY: the range lies inside one live allocation that starts on a 2 MiB boundary, so it
    // is page-aligned; MADV_HUGEPAGE changes no content and failure is harmless.
    let _ = unsafe { libc::madvise(start, bytes, libc::MADV_HUGEPAGE) };
}

#[cfg(not(target_os = "linux"))]
fn advise_huge_pages(_start: *mut std::ffi::c_void, _bytes: usize) {}

impl Deref for LeafTable {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        match &self.storage {
            Storage::Small(values) => values,
            // SAFETY: `ptr` holds `len` initialised floats for as long as `self` lives.
            Storage::Aligned { ptr, len, .. } => unsafe {
                std::slice::from_raw_parts(ptr.as_ptr(), *len)
            },
        }
    }
}

impl Drop for LeafTable {
    fn drop(&mut self) {
        if let Storage::Aligned { ptr, layout, .. } = &self.storage {
            // SAFETY: allocated in `new` with this very layout and not freed before.
            unsafe { alloc::dealloc(ptr.as_ptr().cast(), *layout) };
        }
    }
}

impl Clone for LeafTable {
    fn clone(&self) -> Self {
        Self::new(self.to_vec())
    }
}

impl PartialEq for LeafTable {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl std::fmt::Debug for LeafTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let placement = match self.storage {
            Storage::Small(_) => "small",
            Storage::Aligned { .. } => "2 MiB aligned",
        };
        write!(f, "LeafTable({} floats, {placement})", self.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_and_large_tables_keep_their_values_in_order() {
        for len in [
            0usize,
            1,
            1000,
            HUGE_PAGE_BYTES / 4 - 1,
            HUGE_PAGE_BYTES / 4,
            1_234_567,
        ] {
            let values: Vec<f32> = (0..len).map(|i| i as f32 * 0.5 - 3.0).collect();
            let table = LeafTable::new(values.clone());
            assert_eq!(&*table, &values[..], "len {len}");
            assert_eq!(table.clone(), table, "len {len}");
        }
    }

    #[test]
    fn a_table_of_whole_huge_pages_starts_on_a_huge_page_boundary() {
        let table = LeafTable::new(vec![1.0; HUGE_PAGE_BYTES / 2]);
        assert_eq!(table.as_ptr() as usize % HUGE_PAGE_BYTES, 0);
        let small = LeafTable::new(vec![1.0; 16]);
        assert!(matches!(small.storage, Storage::Small(_)));
    }
}
