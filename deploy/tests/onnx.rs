//! `deploy::onnx::export`: the Q-network as an ONNX model, run by tract (an ONNX runtime that
//! shares no code with tenon), agrees with the native forward to 1e-5 over a 300-step episode,
//! the LSTM states carried from step to step through the model's inputs and outputs.

use std::path::{Path, PathBuf};

use protocol::Skill;
use skills::network::{LstmState, QNetwork};
use tract_onnx::prelude::*;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../testdata/skills")
        .join(format!("{name}.safetensors"))
}

/// The `k`-th observation of a made-up episode: forces and moments that drift and turn, a
/// position that wanders (all within the scaled state's usual range).
fn observation(k: usize) -> [f32; 7] {
    let t = k as f32 * 0.07;
    [
        0.8 * t.sin(),
        0.6 * (1.3 * t).cos(),
        -1.0 + 0.2 * (0.5 * t).sin(),
        0.4 * (0.9 * t).sin(),
        -0.3 * (1.7 * t).cos(),
        0.5 * (0.2 * t).cos(),
        -0.5 * (0.3 * t).sin(),
    ]
}

fn tensor(dims: &[usize], v: &[f32]) -> TValue {
    Tensor::from_shape(dims, v).expect("a tensor").into()
}

fn values(v: &TValue) -> Vec<f32> {
    v.to_plain_array_view::<f32>()
        .expect("f32")
        .iter()
        .copied()
        .collect()
}

fn round_trip(skill: Skill, net: &QNetwork) -> f32 {
    let bytes = deploy::onnx::export(net);
    let model = tract_onnx::onnx()
        .model_for_read(&mut bytes.as_slice())
        .expect("tract reads the model")
        .into_optimized()
        .expect("optimised")
        .into_runnable()
        .expect("runnable");
    let shape = net.shape();
    let (h1, h2, a) = (
        usize::from(shape.h1),
        usize::from(shape.h2),
        usize::from(shape.actions),
    );
    let mut state = LstmState::zeros(&shape);
    let mut onnx_state = (vec![0.0; h1], vec![0.0; h1], vec![0.0; h2], vec![0.0; h2]);
    let mut q = vec![0.0f32; a];
    let mut worst = 0.0f32;
    for k in 0..300 {
        let x = observation(k);
        net.step(&mut state, &x, &mut q);
        let out = model
            .run(tvec![
                tensor(&[1, 1, 7], &x),
                tensor(&[1, 1, h1], &onnx_state.0),
                tensor(&[1, 1, h1], &onnx_state.1),
                tensor(&[1, 1, h2], &onnx_state.2),
                tensor(&[1, 1, h2], &onnx_state.3),
            ])
            .expect("a step");
        let onnx_q = values(&out[0]);
        assert_eq!(onnx_q.len(), a, "{skill}: Q has one value per action");
        onnx_state = (
            values(&out[1]),
            values(&out[2]),
            values(&out[3]),
            values(&out[4]),
        );
        for (x, y) in q.iter().zip(&onnx_q) {
            worst = worst.max((x - y).abs());
        }
        for (x, y) in state.to_flat().iter().zip(
            [
                &onnx_state.0[..],
                &onnx_state.1,
                &onnx_state.2,
                &onnx_state.3,
            ]
            .concat(),
        ) {
            worst = worst.max((x - y).abs());
        }
    }
    worst
}

#[test]
fn the_onnx_model_steps_as_the_native_network_does_for_both_skills() {
    for (name, skill) in [("search", Skill::Search), ("insertion", Skill::Insertion)] {
        let net = deploy::load_skill(&fixture(name), skill).expect("the fixture");
        let worst = round_trip(skill, &net);
        eprintln!("{skill} 20/15: largest difference {worst:e} over 300 steps");
        assert!(
            worst <= 1e-5,
            "{skill}: largest difference {worst:e} over 300 steps"
        );
        // Random weights of a larger network, so that the layout is not the fixture's luck.
        let shape = protocol::wire::NetworkShape {
            h1: 32,
            h2: 24,
            ..net.shape()
        };
        let big = QNetwork::random(shape, 9).expect("network");
        let worst = round_trip(skill, &big);
        eprintln!("{skill} 32/24: largest difference {worst:e} over 300 steps");
        assert!(worst <= 1e-5, "{skill} 32/24: largest difference {worst:e}");
    }
}
