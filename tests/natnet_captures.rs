//! Golden tests on the real Motive captures in `tests/data/natnet/` (see its README for
//! provenance): every file decodes with the version in its name, consumes every byte, and
//! re-emits byte for byte (server info after zeroing the garbage in its name buffer).

use facebridge::wire::natnet::*;

fn data_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/natnet")
}

/// Every `.bin` capture with the bitstream version taken from its name (`…-natnet-X.Y-…`).
fn captures() -> Vec<(String, Version, Vec<u8>)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(data_dir()).expect("tests/data/natnet exists") {
        let path = entry.expect("readable dir entry").path();
        if path.extension().is_none_or(|e| e != "bin") {
            continue;
        }
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .expect("utf-8 name")
            .to_string();
        let ver = name
            .split("natnet-")
            .nth(1)
            .and_then(|s| s.split('-').next())
            .expect("version in name");
        let v: Version = ver.parse().expect("parsable version");
        out.push((name, v, std::fs::read(&path).expect("readable capture")));
    }
    out.sort();
    out
}

#[test]
fn every_capture_decodes_and_reemits_byte_exact() {
    let all = captures();
    assert_eq!(all.len(), 39, "all capture files present");
    for (name, v, bytes) in &all {
        let packet = Packet::parse(bytes, *v).unwrap_or_else(|e| panic!("{name}: {e}"));
        let msg = packet.to_message();
        let mut out = vec![0u8; msg.buffer_len()];
        let n = msg
            .emit(&mut out)
            .unwrap_or_else(|e| panic!("{name}: emit {e}"));
        assert_eq!(n, msg.buffer_len(), "{name}");
        let mut expected = bytes.clone();
        if let Packet::ServerInfo(info) = &packet {
            // Motive leaves garbage after the NUL of the 256-byte name (pitfall 2); `emit` zeroes it.
            let name_len = info.sender.name().len();
            expected[4 + name_len..4 + NAME_FIELD_LEN].fill(0);
        }
        assert_eq!(out, expected, "{name}: re-emit differs");
    }
}
