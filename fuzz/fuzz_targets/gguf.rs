//! Fuzzes `lernr::tasks::fuzz::gguf`; see its documentation for the input's layout.
#![no_main]

libfuzzer_sys::fuzz_target!(
    // Third-party panics that lernr catches and turns into errors are not crashes; any other panic is.
    init: lernr::core::panic_guard::install_quiet_hook(),
    |data: &[u8]| lernr::tasks::fuzz::gguf(data)
);
