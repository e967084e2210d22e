//! Helpers the binaries' end-to-end tests share.
#![allow(dead_code)]

/// Entity paths in an `.rrd` file.
#[cfg(feature = "rerun")]
pub fn recorded_entities(rrd: &std::path::Path) -> std::collections::BTreeSet<String> {
    let reader = std::io::BufReader::new(std::fs::File::open(rrd).unwrap());
    let mut entities = std::collections::BTreeSet::new();
    for msg in rerun::external::re_log_encoding::DecoderApp::decode_eager(reader).unwrap() {
        if let rerun::log::LogMsg::ArrowMsg(_, arrow) = &msg.expect("every message decodes") {
            let chunk = rerun::log::Chunk::from_arrow_msg(arrow).unwrap();
            entities.insert(chunk.entity_path().to_string());
        }
    }
    entities
}
