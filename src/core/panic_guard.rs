//! Panics of third-party parsers turned into errors.
//!
//! Some readers lernr calls panic on malformed input instead of returning an error (tobj on damaged OBJ and MTL
//! files, candle's pickle reader on damaged checkpoints; both found by fuzzing, see `docs/fuzzing.md`). Each such
//! call runs inside [`catch_foreign_panic`], which returns the panic as an error message. [`install_quiet_hook`]
//! keeps those caught panics off stderr (the binary and the fuzz targets install it); every other panic still
//! reaches the previous hook: a panic of lernr's own code is a bug and is reported as one.

use std::cell::Cell;

thread_local! {
    static GUARDED: Cell<usize> = const { Cell::new(0) };
}

/// Runs `f`, returning its panic (if any) as the panic's message. For third-party code only: lernr's own code
/// returns errors.
pub fn catch_foreign_panic<T>(f: impl FnOnce() -> T) -> std::result::Result<T, String> {
    GUARDED.with(|g| g.set(g.get() + 1));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    GUARDED.with(|g| g.set(g.get() - 1));
    result.map_err(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into())
    })
}

/// Whether this thread is inside [`catch_foreign_panic`].
pub fn in_foreign_guard() -> bool {
    GUARDED.with(|g| g.get() > 0)
}

/// Installs a panic hook that is silent for panics [`catch_foreign_panic`] will catch (they become errors, logged at
/// debug level) and hands every other panic to the hook installed before it.
pub fn install_quiet_hook() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if in_foreign_guard() {
            tracing::debug!("caught a third-party panic: {info}");
        } else {
            previous(info);
        }
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_foreign_panic_becomes_its_message_and_the_guard_is_left() {
        let r: std::result::Result<(), String> =
            catch_foreign_panic(|| panic!("index {} out of range", 4));
        assert_eq!(r.unwrap_err(), "index 4 out of range");
        assert!(!in_foreign_guard());
        assert_eq!(catch_foreign_panic(|| 7).unwrap(), 7);
    }
}
