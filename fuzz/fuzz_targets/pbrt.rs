#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| rackfocus_bundle::fuzzing::pbrt(data));
