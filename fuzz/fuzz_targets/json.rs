#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(json) = instant3d::io::json::Json::parse(text) {
        let _ = instant3d::io::json::Json::parse(&json.to_pretty_string())
            .expect("what we write, we read");
    }
});
