//! Recycled f32 buffers for the hot loops: an encoder pass needs ~35 MB of intermediate planes, and allocating
//! them fresh for every frame made the system allocator map and unmap pages all the time (1.1 M page faults in
//! 200 single-frame encodes, a third of the time). Buffers taken here and handed back with [`recycle`] are
//! reused by the next pass on any thread.

use std::sync::Mutex;

/// At most this many buffers wait in the pool …
const MAX_BUFFERS: usize = 64;
/// … holding at most this many f32 in all (1 GiB).
const MAX_FLOATS: usize = 1 << 28;

static POOL: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());

fn pool() -> std::sync::MutexGuard<'static, Vec<Vec<f32>>> {
    POOL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A buffer of `len` floats whose contents are left over from earlier use (initialised, but arbitrary): for
/// outputs that are overwritten in full.
pub(crate) fn take(len: usize) -> Vec<f32> {
    let reused = {
        let mut pool = pool();
        // The shortest buffer already that long (nothing to fill), else the smallest that fits.
        let best = pool
            .iter()
            .enumerate()
            .filter(|(_, b)| b.len() >= len)
            .min_by_key(|(_, b)| b.len())
            .or_else(|| {
                pool.iter()
                    .enumerate()
                    .filter(|(_, b)| b.capacity() >= len)
                    .min_by_key(|(_, b)| b.capacity())
            })
            .map(|(i, _)| i);
        best.map(|i| pool.swap_remove(i))
    };
    match reused {
        Some(mut b) => {
            if b.len() > len {
                b.truncate(len);
            } else {
                b.resize(len, 0.0);
            }
            b
        }
        None => vec![0f32; len],
    }
}

/// Hands `buffer` back for reuse (dropped when the pool is full; tiny buffers are not worth keeping).
pub(crate) fn recycle(buffer: Vec<f32>) {
    if buffer.capacity() < 1 << 14 {
        return;
    }
    let mut pool = pool();
    let held: usize = pool.iter().map(|b| b.capacity()).sum();
    if pool.len() < MAX_BUFFERS && held + buffer.capacity() <= MAX_FLOATS {
        pool.push(buffer);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taken_buffers_have_the_asked_length() {
        let mut a = take(1 << 15);
        a.fill(7.0);
        recycle(a);
        let b = take(1 << 14);
        assert_eq!(b.len(), 1 << 14);
        recycle(b);
        let z = take(1 << 16);
        assert_eq!(z.len(), 1 << 16);
        recycle(z);
    }
}
