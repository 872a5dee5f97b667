//! Seeded initial weights are bit-identical across refactors: every backbone (with the LSTM and FC
//! heads) built from a seeded `Device::flex()` hashes to the values the code gave before the
//! `models/` split. A change here means the order of parameter initialisation (RNG draws) changed.
#![allow(clippy::unwrap_used)]

use crate::common::tiny;
use actorcast_zoo::burn::module::{Module, ModuleVisitor, Param};
use actorcast_zoo::burn::tensor::{Device, Tensor};
use actorcast_zoo::{Backbone, Decoder, LossKind};

/// FNV-1a over every float parameter's shape and f32 bits, in visit order.
struct Hash(u64);

impl Hash {
    fn eat(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}

impl ModuleVisitor for Hash {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        for d in t.dims() {
            self.eat(&(d as u64).to_le_bytes());
        }
        for v in t.into_data().try_to_vec::<f32>().unwrap() {
            self.eat(&v.to_bits().to_le_bytes());
        }
    }
}

fn init_hash(backbone: Backbone, decoder: Decoder, loss: LossKind, seed: u64) -> u64 {
    let size = if backbone == Backbone::Alexnet { 64 } else { 32 };
    let cfg = tiny(backbone, decoder, loss, size);
    let device = Device::flex();
    device.seed(seed);
    let net = cfg.init(&device);
    let mut h = Hash(0xcbf2_9ce4_8422_2325);
    net.visit(&mut h);
    h.0
}

// Recorded from the code before the `models/` split (flat `backbone.rs`, `model.rs`).
// One test function: the seeded RNG is shared, so the networks are built one after the other.
#[test]
fn seeded_initial_weights_are_bit_identical() {
    let _guard = crate::common::serial();
    let lstm = Decoder::Lstm { hidden: 8, increments: true };
    let cases = [
        ("mobilenet_v2 x0.25, lstm, nll", Backbone::MobilenetV2, lstm, LossKind::Nll, 0xff33_25fd_baaa_7277),
        ("mobilenet_v2 x0.25, fc, mse", Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 0xb146_e272_c911_c85b),
        ("resnet50, lstm, nll", Backbone::Resnet50, lstm, LossKind::Nll, 0x12f2_b681_a50b_5ff3),
        ("vgg19, fc, nll", Backbone::Vgg19, Decoder::Fc, LossKind::Nll, 0xd2ec_6cd6_ffb0_ba69),
        ("alexnet, lstm, mse", Backbone::Alexnet, lstm, LossKind::Mse, 0xebff_f4e1_6255_4127),
    ];
    let mut got = Vec::new();
    for (i, &(name, b, d, l, _)) in cases.iter().enumerate() {
        let h = init_hash(b, d, l, 17 + i as u64);
        // Built twice from the same seed: the same weights (the hash is meaningful).
        assert_eq!(h, init_hash(b, d, l, 17 + i as u64), "{name}: not reproducible");
        got.push(h);
    }
    // Another seed, other weights.
    let (_, b, d, l, _) = cases[0];
    assert_ne!(got[0], init_hash(b, d, l, 1017), "the hash does not depend on the seed");
    for ((name, ..), h) in cases.iter().zip(&got) {
        println!("{name}: {h:#018x}");
    }
    for ((name, .., want), h) in cases.iter().zip(&got) {
        assert_eq!(h, want, "{name}: initial weights changed ({h:#018x}, want {want:#018x})");
    }
}
