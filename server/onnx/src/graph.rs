//! Exposing an intermediate tensor of an ONNX model as an extra graph output, in memory.
//!
//! A shipped backbone (EfficientNet-Lite0) outputs only its class logits and pooled features;
//! the one-shot point predictor needs a spatial feature map from inside it. The usual trick for
//! dumping intermediates is to append a `ValueInfoProto` carrying only the tensor's name to
//! `graph.output`: ONNX Runtime infers its type and shape. [`add_outputs`] does that on the
//! model's bytes, which are then loaded from memory; the file on disk is never changed.
//!
//! Why hand-written protobuf: no maintained crate edits ONNX graphs without pulling in a full
//! protobuf stack and the generated ONNX schema, and the edit needs four field numbers. Only the
//! wire format is parsed (varints and length-delimited fields), only along the path
//! ModelProto → GraphProto → NodeProto / ValueInfoProto; every other field is copied byte for
//! byte, so the rest of the model (weights, opsets, metadata) is untouched.
//!
//! Field numbers (onnx.proto3): `ModelProto.graph = 7`; `GraphProto.node = 1`,
//! `GraphProto.output = 12`; `NodeProto.output = 2`, `NodeProto.op_type = 4`;
//! `ValueInfoProto.name = 1`.

use thiserror::Error;

const MODEL_GRAPH: u32 = 7;
const GRAPH_NODE: u32 = 1;
const GRAPH_OUTPUT: u32 = 12;
const NODE_OUTPUT: u32 = 2;
const NODE_OP_TYPE: u32 = 4;
const VALUE_INFO_NAME: u32 = 1;

const WIRE_VARINT: u8 = 0;
const WIRE_I64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_I32: u8 = 5;

/// Why a model's bytes could not be read or edited. `at` is a byte offset into the message
/// named by `within`.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GraphError {
    #[error(
        "not an ONNX model (truncated or not protobuf): {problem} at byte {at} of the {within}"
    )]
    Malformed {
        within: &'static str,
        at: usize,
        problem: String,
    },
    #[error("not an ONNX model: it has no graph (ModelProto field 7)")]
    NoGraph,
    #[error("not an ONNX model: it has {count} graphs (ModelProto field 7 repeated)")]
    SeveralGraphs { count: usize },
    #[error(
        "the model has no tensor `{name}` (no node outputs it); some of its nodes' outputs: {candidates}"
    )]
    NoSuchTensor { name: String, candidates: String },
}

/// One node of the graph: its operator and the tensors it outputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    pub op_type: String,
    pub outputs: Vec<String>,
}

/// One protobuf field: number, wire type, and its bytes (the payload for length-delimited
/// fields, the raw encoding otherwise) with the span of the whole field in the message.
struct Field<'a> {
    number: u32,
    wire: u8,
    payload: &'a [u8],
    span: std::ops::Range<usize>,
}

fn read_varint(bytes: &[u8], at: &mut usize, within: &'static str) -> Result<u64, GraphError> {
    let start = *at;
    let mut value = 0u64;
    for shift in (0..64).step_by(7) {
        let Some(&b) = bytes.get(*at) else {
            return Err(GraphError::Malformed {
                within,
                at: start,
                problem: "a varint runs past the end".into(),
            });
        };
        *at += 1;
        value |= u64::from(b & 0x7f) << shift;
        if b < 0x80 {
            return Ok(value);
        }
    }
    Err(GraphError::Malformed {
        within,
        at: start,
        problem: "a varint longer than 10 bytes".into(),
    })
}

/// Every top-level field of a message, in order.
fn fields<'a>(bytes: &'a [u8], within: &'static str) -> Result<Vec<Field<'a>>, GraphError> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let start = at;
        let key = read_varint(bytes, &mut at, within)?;
        let number = u32::try_from(key >> 3).unwrap_or(0);
        let wire = (key & 7) as u8;
        let bad = |problem: String| GraphError::Malformed {
            within,
            at: start,
            problem,
        };
        if number == 0 {
            return Err(bad(format!("field number 0 (key {key:#x})")));
        }
        let len = match wire {
            WIRE_VARINT => {
                read_varint(bytes, &mut at, within)?;
                0
            }
            WIRE_I64 => 8,
            WIRE_I32 => 4,
            WIRE_LEN => {
                let len = read_varint(bytes, &mut at, within)?;
                usize::try_from(len).map_err(|_| bad(format!("length {len} too large")))?
            }
            other => return Err(bad(format!("wire type {other} (field {number})"))),
        };
        let payload_start = at;
        let end = at
            .checked_add(len)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| {
                bad(format!(
                    "field {number} needs {len} bytes, {} are left",
                    bytes.len() - payload_start
                ))
            })?;
        at = end;
        let payload = if wire == WIRE_LEN {
            &bytes[payload_start..end]
        } else {
            &bytes[start..end]
        };
        out.push(Field {
            number,
            wire,
            payload,
            span: start..end,
        });
    }
    Ok(out)
}

fn write_varint(out: &mut Vec<u8>, mut value: u64) {
    while value >= 0x80 {
        out.push((value as u8 & 0x7f) | 0x80);
        value >>= 7;
    }
    out.push(value as u8);
}

fn write_len_field(out: &mut Vec<u8>, number: u32, payload: &[u8]) {
    write_varint(out, u64::from(number) << 3 | u64::from(WIRE_LEN));
    write_varint(out, payload.len() as u64);
    out.extend_from_slice(payload);
}

fn text(payload: &[u8], within: &'static str) -> Result<String, GraphError> {
    String::from_utf8(payload.to_vec()).map_err(|_| GraphError::Malformed {
        within,
        at: 0,
        problem: "a name that is not UTF-8".into(),
    })
}

/// The graph field of a model, checked to be there once.
fn graph_field<'a>(model: &'a [u8]) -> Result<Field<'a>, GraphError> {
    let mut graphs: Vec<Field<'a>> = fields(model, "model")?
        .into_iter()
        .filter(|f| f.number == MODEL_GRAPH)
        .collect();
    match graphs.len() {
        0 => Err(GraphError::NoGraph),
        1 => match graphs.pop() {
            Some(g) if g.wire == WIRE_LEN => Ok(g),
            _ => Err(GraphError::Malformed {
                within: "model",
                at: 0,
                problem: "the graph field is not length-delimited".into(),
            }),
        },
        count => Err(GraphError::SeveralGraphs { count }),
    }
}

/// The graph's nodes, in order.
pub fn nodes(model: &[u8]) -> Result<Vec<NodeInfo>, GraphError> {
    let graph = graph_field(model)?;
    let mut out = Vec::new();
    for node in fields(graph.payload, "graph")?
        .into_iter()
        .filter(|f| f.number == GRAPH_NODE && f.wire == WIRE_LEN)
    {
        let mut info = NodeInfo {
            op_type: String::new(),
            outputs: Vec::new(),
        };
        for f in fields(node.payload, "node")? {
            match (f.number, f.wire) {
                (NODE_OUTPUT, WIRE_LEN) => info.outputs.push(text(f.payload, "node")?),
                (NODE_OP_TYPE, WIRE_LEN) => info.op_type = text(f.payload, "node")?,
                _ => {}
            }
        }
        out.push(info);
    }
    Ok(out)
}

/// The names of the graph's outputs, in order.
pub fn outputs(model: &[u8]) -> Result<Vec<String>, GraphError> {
    let graph = graph_field(model)?;
    let mut out = Vec::new();
    for output in fields(graph.payload, "graph")?
        .into_iter()
        .filter(|f| f.number == GRAPH_OUTPUT && f.wire == WIRE_LEN)
    {
        let name = fields(output.payload, "value info")?
            .into_iter()
            .find(|f| f.number == VALUE_INFO_NAME && f.wire == WIRE_LEN)
            .map(|f| text(f.payload, "value info"))
            .transpose()?
            .unwrap_or_default();
        out.push(name);
    }
    Ok(out)
}

/// The model with each of `names` (tensors some node outputs) appended to the graph's outputs
/// as a name-only value info; a name that already is an output is left as it is. A name no
/// node outputs is a [`GraphError::NoSuchTensor`] listing some that exist.
pub fn add_outputs(model: &[u8], names: &[&str]) -> Result<Vec<u8>, GraphError> {
    let graph = graph_field(model)?;
    let existing = outputs(model)?;
    let nodes = nodes(model)?;
    let mut appended = graph.payload.to_vec();
    for &name in names {
        if existing.iter().any(|e| e == name) {
            continue;
        }
        if !nodes.iter().any(|n| n.outputs.iter().any(|o| o == name)) {
            // The last nodes' outputs are the likeliest intended ones (the later stages).
            let candidates = nodes
                .iter()
                .filter(|n| !matches!(n.op_type.as_str(), "Clip" | "Relu" | "Constant"))
                .flat_map(|n| {
                    n.outputs
                        .iter()
                        .map(move |o| format!("{o} ({})", n.op_type))
                })
                .collect::<Vec<_>>();
            let tail = &candidates[candidates.len().saturating_sub(12)..];
            return Err(GraphError::NoSuchTensor {
                name: name.to_owned(),
                candidates: tail.join(", "),
            });
        }
        let mut value_info = Vec::new();
        write_len_field(&mut value_info, VALUE_INFO_NAME, name.as_bytes());
        write_len_field(&mut appended, GRAPH_OUTPUT, &value_info);
    }
    let mut out = Vec::with_capacity(model.len() + appended.len() - graph.payload.len());
    out.extend_from_slice(&model[..graph.span.start]);
    write_len_field(&mut out, MODEL_GRAPH, &appended);
    out.extend_from_slice(&model[graph.span.end..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // test code

    use super::*;

    /// A tiny model: ir_version 8, a graph of one Conv `x → y` with output `y`, an opset import.
    fn tiny_model() -> Vec<u8> {
        let mut node = Vec::new();
        write_len_field(&mut node, 1, b"x"); // input
        write_len_field(&mut node, NODE_OUTPUT, b"y");
        write_len_field(&mut node, NODE_OP_TYPE, b"Conv");
        let mut y = Vec::new();
        write_len_field(&mut y, VALUE_INFO_NAME, b"y");
        let mut graph = Vec::new();
        write_len_field(&mut graph, GRAPH_NODE, &node);
        write_len_field(&mut graph, 2, b"tiny"); // name
        write_len_field(&mut graph, GRAPH_OUTPUT, &y);
        let mut model = vec![0x08, 0x08]; // ir_version = 8
        write_len_field(&mut model, MODEL_GRAPH, &graph);
        let opset = [0x10, 13]; // version = 13
        write_len_field(&mut model, 8, &opset);
        model
    }

    #[test]
    fn varints_round_trip() {
        for v in [0u64, 1, 127, 128, 300, 1 << 32, u64::MAX] {
            let mut out = Vec::new();
            write_varint(&mut out, v);
            let mut at = 0;
            assert_eq!(read_varint(&out, &mut at, "model").unwrap(), v);
            assert_eq!(at, out.len());
        }
    }

    #[test]
    fn an_output_is_appended_and_everything_else_is_kept() {
        let model = tiny_model();
        assert_eq!(outputs(&model).unwrap(), ["y"]);
        // Already an output: the model comes back byte for byte.
        assert_eq!(add_outputs(&model, &["y"]).unwrap(), model);
        let nodes = nodes(&model).unwrap();
        assert_eq!(
            nodes,
            [NodeInfo {
                op_type: "Conv".into(),
                outputs: vec!["y".into()]
            }]
        );
        // A graph whose length needs a second varint byte after the edit keeps the fields
        // after it intact.
        let long = "t".repeat(200);
        let mut node = Vec::new();
        write_len_field(&mut node, NODE_OUTPUT, long.as_bytes());
        let mut graph = Vec::new();
        write_len_field(&mut graph, GRAPH_NODE, &node);
        let mut model2 = Vec::new();
        write_len_field(&mut model2, MODEL_GRAPH, &graph);
        write_len_field(&mut model2, 14, b"metadata");
        let edited = add_outputs(&model2, &[&long]).unwrap();
        assert_eq!(outputs(&edited).unwrap(), std::slice::from_ref(&long));
        let tail = fields(&edited, "model").unwrap();
        assert_eq!(tail.len(), 2);
        assert_eq!((tail[1].number, tail[1].payload), (14, &b"metadata"[..]));
        // Edited twice: the second call sees the first's output.
        assert_eq!(add_outputs(&edited, &[&long]).unwrap(), edited);
    }

    #[test]
    fn unknown_names_and_broken_files_say_what_is_wrong() {
        let model = tiny_model();
        let err = add_outputs(&model, &["z"]).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("`z`") && text.contains("y (Conv)"), "{text}");
        assert!(matches!(err, GraphError::NoSuchTensor { .. }));
        // Truncated anywhere inside the graph: a Malformed error, never a panic.
        for cut in 1..model.len() - 4 {
            let err = add_outputs(&model[..cut], &["y"]).unwrap_err();
            assert!(
                matches!(err, GraphError::Malformed { .. } | GraphError::NoGraph),
                "cut {cut}: {err}"
            );
        }
        let err = add_outputs(&model[..10], &["y"]).unwrap_err().to_string();
        assert!(
            err.contains("truncated") && err.contains("field 7"),
            "{err}"
        );
        // Not protobuf at all (a PNG header, text).
        let err = add_outputs(b"\x89PNG\r\n\x1a\n", &["y"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("not an ONNX model"), "{err}");
        assert!(matches!(add_outputs(b"", &["y"]), Err(GraphError::NoGraph)));
        let mut two = model.clone();
        two.extend_from_slice(&model);
        assert!(matches!(
            add_outputs(&two, &["y"]),
            Err(GraphError::SeveralGraphs { count: 2 })
        ));
    }

    /// The real backbone: its stage outputs come back from ONNX Runtime with their NCHW shapes.
    #[test]
    fn onnx_runtime_returns_an_appended_feature_map() {
        let path = crate::models_dir().join("efficientnet_lite0.onnx");
        let Ok(model) = std::fs::read(&path) else {
            noir_testkit::skip(
                "the feature map test",
                &format!("{} is missing", path.display()),
            );
            return;
        };
        let lib = match crate::runtime::locate(None) {
            Ok(lib) => lib,
            Err(e) => {
                noir_testkit::skip("the feature map test", &format!("no ONNX Runtime: {e}"));
                return;
            }
        };
        crate::runtime::init(&lib).unwrap();
        let edited = add_outputs(&model, &["add_92", "add_57"]).unwrap();
        assert_eq!(
            outputs(&edited).unwrap(),
            ["logits", "features", "add_92", "add_57"]
        );
        let mut session = ort::session::Session::builder()
            .and_then(|b| b.with_intra_threads(1))
            .and_then(|b| b.commit_from_memory(&edited))
            .unwrap();
        let input =
            ort::value::Tensor::from_array(([1usize, 3, 224, 224], vec![0.1f32; 3 * 224 * 224]))
                .unwrap();
        let out = session.run(ort::inputs!["input" => input]).unwrap();
        let (shape, data) = out["add_92"].try_extract_tensor::<f32>().unwrap();
        assert_eq!(shape.to_vec(), [1, 80, 14, 14]);
        assert!(data.iter().all(|v| v.is_finite()));
        let (shape, _) = out["add_57"].try_extract_tensor::<f32>().unwrap();
        assert_eq!(shape.to_vec(), [1, 40, 28, 28]);
        let (shape, _) = out["features"].try_extract_tensor::<f32>().unwrap();
        assert_eq!(shape.to_vec(), [1, 1280]);
    }
}
