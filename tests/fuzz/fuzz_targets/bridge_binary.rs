#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| laser_twin_fuzz::bridge_binary(data));
