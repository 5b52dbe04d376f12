//! The Q-network as an ONNX model, for hosts that run ONNX rather than tenon: two ONNX `LSTM`
//! operators (opset 14) and a `Gemm` head, one 40 ms step per run, the LSTM states explicit
//! inputs and outputs so that the host carries them from step to step as the actor does.
//!
//! Inputs: `observation` [1, 1, 7] (seq, batch, eq. (1)/(11)'s state as `skills::observe`
//! scales it), `h1`, `c1` [1, 1, H1], `h2`, `c2` [1, 1, H2] (zeros at an episode's start).
//! Outputs: `q` [1, A] (Q(s, ·)), `h1_out`, `c1_out`, `h2_out`, `c2_out`.
//!
//! The protobuf is written by hand (onnx.proto3's field numbers, cited at each message), so the
//! edge build needs no protobuf library. PyTorch's gate order (i, f, g, o), which the
//! checkpoint keeps, becomes ONNX's (i, o, f, c); the two biases become `B` = [Wb, Rb].

use skills::network::QNetwork;

/// onnx.proto3's `TensorProto.DataType.FLOAT`.
const FLOAT: u64 = 1;
/// onnx.proto3's `AttributeProto.AttributeType.INT`.
const ATTR_INT: u64 = 2;
/// The opset the model is written for.
pub const OPSET: u64 = 14;
/// The IR version of opset 14 (ONNX 1.9).
const IR_VERSION: u64 = 7;

/// A protobuf message under construction (proto3 wire format: varints and length-delimited
/// fields).
#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn varint(&mut self, mut v: u64) {
        loop {
            let byte = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                self.0.push(byte);
                return;
            }
            self.0.push(byte | 0x80);
        }
    }

    fn key(&mut self, field: u32, wire_type: u8) {
        self.varint((u64::from(field) << 3) | u64::from(wire_type));
    }

    fn int(&mut self, field: u32, v: u64) -> &mut Self {
        self.key(field, 0);
        self.varint(v);
        self
    }

    fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }

    fn str(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }

    fn msg(&mut self, field: u32, m: &Msg) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

/// `TensorProto` (dims = 1, data_type = 2, name = 8, raw_data = 9), little-endian f32.
fn tensor(name: &str, dims: &[usize], values: &[f32]) -> Msg {
    let mut t = Msg::default();
    for &d in dims {
        t.int(1, d as u64);
    }
    t.int(2, FLOAT).str(8, name);
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}

/// `ValueInfoProto` (name = 1, type = 2) of a float tensor: `TypeProto.tensor_type` = 1,
/// `Tensor.elem_type` = 1, `shape` = 2, `TensorShapeProto.dim` = 1, `dim_value` = 1.
fn value_info(name: &str, dims: &[usize]) -> Msg {
    let mut shape = Msg::default();
    for &d in dims {
        let mut dim = Msg::default();
        dim.int(1, d as u64);
        shape.msg(1, &dim);
    }
    let mut tensor_type = Msg::default();
    tensor_type.int(1, FLOAT).msg(2, &shape);
    let mut ty = Msg::default();
    ty.msg(1, &tensor_type);
    let mut v = Msg::default();
    v.str(1, name).msg(2, &ty);
    v
}

/// `NodeProto` (input = 1, output = 2, name = 3, op_type = 4, attribute = 5).
fn node(op: &str, name: &str, inputs: &[&str], outputs: &[&str], attributes: &[Msg]) -> Msg {
    let mut n = Msg::default();
    for i in inputs {
        n.str(1, i);
    }
    for o in outputs {
        n.str(2, o);
    }
    n.str(3, name).str(4, op);
    for a in attributes {
        n.msg(5, a);
    }
    n
}

/// `AttributeProto` of type INT (name = 1, i = 3, type = 20).
fn attr_int(name: &str, v: i64) -> Msg {
    let mut a = Msg::default();
    a.str(1, name).int(3, v as u64).int(20, ATTR_INT);
    a
}

/// PyTorch's four gate blocks (i, f, g, o), reordered as ONNX's (i, o, f, c).
fn onnx_gates(values: &[f32], hidden: usize) -> Vec<f32> {
    let block = values.len() / 4;
    debug_assert_eq!(block % hidden, 0);
    let part = |k: usize| &values[k * block..(k + 1) * block];
    [part(0), part(3), part(1), part(2)].concat()
}

/// The network's inputs, layer sizes and actions.
fn dims(net: &QNetwork) -> (usize, usize, usize, usize) {
    let s = net.shape();
    let size = usize::from;
    (size(s.inputs), size(s.h1), size(s.h2), size(s.actions))
}

/// The graph's initializers (GraphProto field 5): per layer W [1, 4H, in], R [1, 4H, H] and
/// B [1, 8H] in ONNX's gate order, the head, and the Squeeze axes.
fn initializers(g: &mut Msg, net: &QNetwork) {
    let (inputs, h1, h2, actions) = dims(net);
    let t: std::collections::HashMap<String, (Vec<usize>, Vec<f32>)> = net
        .named_tensors()
        .into_iter()
        .map(|(n, d, v)| (n, (d, v.to_vec())))
        .collect();
    let get = |n: &str| {
        t.get(n)
            .map(|(d, v)| (d.clone(), v.clone()))
            .unwrap_or_default()
    };
    for (layer, inp, hid) in [("lstm1", inputs, h1), ("lstm2", h1, h2)] {
        let (_, w) = get(&format!("{layer}.weight_ih_l0"));
        let (_, r) = get(&format!("{layer}.weight_hh_l0"));
        let (_, bi) = get(&format!("{layer}.bias_ih_l0"));
        let (_, bh) = get(&format!("{layer}.bias_hh_l0"));
        g.msg(
            5,
            &tensor(
                &format!("{layer}.W"),
                &[1, 4 * hid, inp],
                &onnx_gates(&w, hid),
            ),
        );
        g.msg(
            5,
            &tensor(
                &format!("{layer}.R"),
                &[1, 4 * hid, hid],
                &onnx_gates(&r, hid),
            ),
        );
        let b = [onnx_gates(&bi, hid), onnx_gates(&bh, hid)].concat();
        g.msg(5, &tensor(&format!("{layer}.B"), &[1, 8 * hid], &b));
    }
    let (_, hw) = get("head.weight");
    let (_, hb) = get("head.bias");
    g.msg(5, &tensor("head.weight", &[actions, h2], &hw));
    g.msg(5, &tensor("head.bias", &[actions], &hb));
    g.msg(5, &tensor_i64("squeeze_axes_1", &[1]));
    g.msg(5, &tensor_i64("squeeze_axes_0", &[0]));
}

/// The network as ONNX bytes (a `ModelProto`: ir_version = 1, producer_name = 2, graph = 7,
/// opset_import = 8).
pub fn export(net: &QNetwork) -> Vec<u8> {
    export_with(net, &[])
}

/// [`export`] with `metadata` as the model's `metadata_props` (ModelProto field 14, each a
/// `StringStringEntryProto`: key = 1, value = 2), where ONNX runtimes show a model's own
/// description: `tenon export` writes the skill file's metadata there.
pub fn export_with(net: &QNetwork, metadata: &[(&str, &str)]) -> Vec<u8> {
    let (inputs, h1, h2, actions) = dims(net);
    let mut g = Msg::default();
    initializers(&mut g, net);
    // LSTM 1: Y1 [1, 1, 1, H1] → squeeze the direction axis → LSTM 2's input [1, 1, H1].
    let nodes = [
        node(
            "LSTM",
            "lstm1",
            &[
                "observation",
                "lstm1.W",
                "lstm1.R",
                "lstm1.B",
                "",
                "h1",
                "c1",
            ],
            &["y1", "h1_out", "c1_out"],
            &[attr_int("hidden_size", h1 as i64)],
        ),
        node("Squeeze", "y1_seq", &["y1", "squeeze_axes_1"], &["x2"], &[]),
        node(
            "LSTM",
            "lstm2",
            &["x2", "lstm2.W", "lstm2.R", "lstm2.B", "", "h2", "c2"],
            &["y2", "h2_out", "c2_out"],
            &[attr_int("hidden_size", h2 as i64)],
        ),
        // Q = h2′ · W_headᵀ + b_head from the new hidden state [1, 1, H2] → [1, H2].
        node(
            "Squeeze",
            "h2_batch",
            &["h2_out", "squeeze_axes_0"],
            &["h2_flat"],
            &[],
        ),
        node(
            "Gemm",
            "head",
            &["h2_flat", "head.weight", "head.bias"],
            &["q"],
            &[attr_int("transB", 1)],
        ),
    ];
    for n in &nodes {
        g.msg(1, n);
    }
    g.str(2, "tenon_q_network");
    for (name, dims) in [
        ("observation", vec![1, 1, inputs]),
        ("h1", vec![1, 1, h1]),
        ("c1", vec![1, 1, h1]),
        ("h2", vec![1, 1, h2]),
        ("c2", vec![1, 1, h2]),
    ] {
        g.msg(11, &value_info(name, &dims));
    }
    for (name, dims) in [
        ("q", vec![1, actions]),
        ("h1_out", vec![1, 1, h1]),
        ("c1_out", vec![1, 1, h1]),
        ("h2_out", vec![1, 1, h2]),
        ("c2_out", vec![1, 1, h2]),
    ] {
        g.msg(12, &value_info(name, &dims));
    }
    let mut opset = Msg::default();
    opset.str(1, "").int(2, OPSET);
    let mut m = Msg::default();
    m.int(1, IR_VERSION)
        .str(2, "tenon")
        .msg(7, &g)
        .msg(8, &opset);
    for (key, value) in metadata {
        let mut entry = Msg::default();
        entry.str(1, key).str(2, value);
        m.msg(14, &entry);
    }
    m.0
}

/// An int64 `TensorProto` (data_type INT64 = 7, int64_data = 7 packed).
fn tensor_i64(name: &str, values: &[i64]) -> Msg {
    let mut t = Msg::default();
    t.int(1, values.len() as u64).int(2, 7).str(8, name);
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}
