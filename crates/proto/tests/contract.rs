//! The `.proto` files are the contract. These tests compile them afresh with protox and
//! check that the generated Rust code agrees: the descriptor it was built from is the same,
//! and messages it encodes decode field by field, by the names the `.proto` gives them.

use prost::Message;
use prost_reflect::{DescriptorPool, DynamicMessage, ReflectMessage, Value};
use rackfocus_proto::v1;
use std::path::Path;

fn fresh() -> prost_types::FileDescriptorSet {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../proto");
    protox::compile([root.join("rackfocus/v1/farm.proto")], [&root]).expect("the protos compile")
}

#[test]
fn generated_code_was_built_from_the_proto_files_as_they_are() {
    let built = prost_types::FileDescriptorSet::decode(v1::FILE_DESCRIPTOR_SET).unwrap();
    assert!(
        built == fresh(),
        "proto/rackfocus/v1 changed since the code was generated: rebuild"
    );
}

fn pool() -> DescriptorPool {
    DescriptorPool::from_file_descriptor_set(fresh()).unwrap()
}

fn decode(name: &str, bytes: &[u8]) -> DynamicMessage {
    let d = pool()
        .get_message_by_name(name)
        .unwrap_or_else(|| panic!("{name} is in the proto"));
    DynamicMessage::decode(d, bytes).unwrap()
}

fn field(m: &DynamicMessage, name: &str) -> Value {
    assert!(
        m.descriptor().get_field_by_name(name).is_some(),
        "{} has no field {name}",
        m.descriptor().full_name()
    );
    m.get_field_by_name(name).unwrap().into_owned()
}

#[test]
fn unit_results_travel_as_the_proto_says() {
    let r = v1::UnitResult {
        worker_id: 7,
        job_id: 3,
        unit_id: 41,
        attempt: 2,
        frame: 5,
        tile: Some(v1::Rect {
            x0: 32,
            y0: 64,
            width: 16,
            height: 8,
        }),
        s0: 64,
        s1: 128,
        pixel_sums: vec![1, 2, 3].into(),
        aov_sums: vec![9].into(),
        invalid_samples: 11,
        rays: 12345,
        trace_seconds: 0.25,
    };
    let m = decode("rackfocus.v1.UnitResult", &r.encode_to_vec());
    assert_eq!(field(&m, "worker_id"), Value::U64(7));
    assert_eq!(field(&m, "job_id"), Value::U64(3));
    assert_eq!(field(&m, "unit_id"), Value::U64(41));
    assert_eq!(field(&m, "attempt"), Value::U32(2));
    assert_eq!(field(&m, "frame"), Value::U32(5));
    assert_eq!(field(&m, "s0"), Value::U64(64));
    assert_eq!(field(&m, "s1"), Value::U64(128));
    assert_eq!(field(&m, "pixel_sums"), Value::Bytes(vec![1, 2, 3].into()));
    assert_eq!(field(&m, "aov_sums"), Value::Bytes(vec![9].into()));
    assert_eq!(field(&m, "invalid_samples"), Value::U64(11));
    assert_eq!(field(&m, "rays"), Value::U64(12345));
    assert_eq!(field(&m, "trace_seconds"), Value::F64(0.25));
    let Value::Message(tile) = field(&m, "tile") else {
        panic!("tile is a message")
    };
    assert_eq!(field(&tile, "x0"), Value::U32(32));
    assert_eq!(field(&tile, "height"), Value::U32(8));
}

#[test]
fn work_units_and_registration_travel_as_the_proto_says() {
    let u = v1::WorkUnit {
        job_id: 1,
        unit_id: 2,
        attempt: 3,
        frame: 4,
        tile: None,
        s0: 5,
        s1: 6,
        scene_hash: "ab".into(),
        overrides: Some(v1::Overrides {
            width: Some(640),
            height: None,
            spp: Some(0),
            seed: Some(9),
            ..Default::default()
        }),
    };
    let m = decode("rackfocus.v1.WorkUnit", &u.encode_to_vec());
    assert_eq!(field(&m, "attempt"), Value::U32(3));
    assert_eq!(field(&m, "scene_hash"), Value::String("ab".into()));
    let Value::Message(o) = field(&m, "overrides") else {
        panic!("overrides is a message")
    };
    assert_eq!(field(&o, "width"), Value::U32(640));
    // proto3 `optional`: a present zero is told apart from an absent value.
    assert!(o.has_field_by_name("spp") && !o.has_field_by_name("height"));

    let r = v1::RegisterRequest {
        name: "n".into(),
        threads: 2,
        protocol_version: rackfocus_proto::PROTOCOL_VERSION,
        build_id: "b".into(),
        capacity: 4,
    };
    let m = decode("rackfocus.v1.RegisterRequest", &r.encode_to_vec());
    assert_eq!(field(&m, "protocol_version"), Value::U32(1));
    assert_eq!(field(&m, "build_id"), Value::String("b".into()));
    assert_eq!(field(&m, "capacity"), Value::U32(4));
}

#[test]
fn the_service_has_the_methods_the_code_serves() {
    let pool = pool();
    let s = pool.get_service_by_name("rackfocus.v1.RenderFarm").unwrap();
    let mut names: Vec<String> = s.methods().map(|m| m.name().to_string()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "Cancel",
            "FetchFrame",
            "FetchScene",
            "Heartbeat",
            "Leave",
            "Register",
            "Report",
            "ReportFailure",
            "Status",
            "Submit",
            "UploadScene",
            "Watch",
            "Work"
        ]
    );
    // The generated server routes exactly these paths.
    for n in &names {
        let path = format!("/rackfocus.v1.RenderFarm/{n}");
        assert!(
            GENERATED.contains(&format!("\"{path}\"")),
            "{path} is in the proto but not served"
        );
    }
}

/// The generated code itself.
const GENERATED: &str = include_str!(concat!(env!("OUT_DIR"), "/rackfocus.v1.rs"));
