//! What a model of each kind holds, counted from its configuration with checked arithmetic:
//! the lower bounds [`RunConfig::check_sizes`](super::RunConfig::check_sizes) compares with the
//! machine's memory.

use crate::network::ModelSpec;

/// What a model of a spec holds, as lower bounds for
/// [`RunConfig::check_sizes`](super::RunConfig::check_sizes): its parameters (`None`: the count
/// overflows), the values one row of a batch makes in its layers (the hidden widths it surely
/// materialises), and the key with its value that sizes it most, to name.
pub(super) struct Footprint {
    pub(super) params: Option<u64>,
    pub(super) width: Option<u64>,
    pub(super) key: (&'static str, usize),
}

pub(super) fn footprint(spec: &ModelSpec) -> Footprint {
    use mts3_train::bounds::{product, sum};
    // A linear layer with bias, i·o + o; `k` of them.
    let lin = |k: usize, i: usize, o: usize| product(&[k, i.saturating_add(1), o]);
    let widths = |w: &[usize]| sum(&w.iter().map(|&x| product(&[x])).collect::<Vec<_>>());
    let largest = |keys: &[(&'static str, usize, Option<u64>)]| {
        keys.iter()
            .rev()
            .max_by_key(|k| k.2.map_or(u128::MAX, u128::from))
            .map_or(("model", 0), |k| (k.0, k.1))
    };
    match spec {
        ModelSpec::Mts3(c) => {
            let parts = c.parameter_parts();
            let value = |f: &str| match f {
                "latent" => c.latent,
                "encoder_hidden" => c.encoder_hidden,
                "control_hidden" => c.control_hidden,
                "abstract_hidden" => c.abstract_hidden,
                _ => c.decoder_hidden,
            };
            let keys: Vec<_> = parts.iter().map(|p| (p.0, value(p.0), p.1)).collect();
            let levels = c.strides.len();
            let width = sum(&[
                widths(&[
                    c.encoder_hidden,
                    c.control_hidden,
                    c.decoder_hidden,
                    c.decoder_hidden,
                ]),
                product(&[levels, c.abstract_hidden]),
                // The fast priors and posteriors: 2m means and 3m covariances each.
                product(&[10, c.latent]),
            ]);
            Footprint {
                params: c.parameter_count(),
                width,
                key: largest(&keys),
            }
        }
        ModelSpec::Lstm(c) | ModelSpec::Gru(c) => {
            let (h, gates) = (c.latent_state, 3);
            let cell = product(&[
                gates,
                h,
                c.latent_obs.saturating_add(c.act_dim).saturating_add(h),
            ]);
            let keys = [
                (
                    "encoder_hidden",
                    c.encoder_hidden,
                    lin(1, c.obs_dim, c.encoder_hidden),
                ),
                ("latent_state", h, cell),
                (
                    "decoder_hidden",
                    c.decoder_hidden,
                    lin(1, h, c.decoder_hidden),
                ),
            ];
            Footprint {
                params: sum(&keys.map(|k| k.2)),
                width: widths(&[c.encoder_hidden, h, c.decoder_hidden]),
                key: largest(&keys),
            }
        }
        ModelSpec::Rkn(c) => rkn_footprint(
            c.latent,
            c.bases,
            [c.encoder_hidden, c.control_hidden, c.decoder_hidden],
            None,
        ),
        ModelSpec::HipRssm(c) => rkn_footprint(
            c.latent,
            c.bases,
            [c.encoder_hidden, c.control_hidden, c.decoder_hidden],
            Some(c.task_hidden),
        ),
        ModelSpec::ArTransformer(c) => {
            transformer_footprint(c.embed, c.layers, c.ff_hidden, ("layers", c.layers))
        }
        ModelSpec::MultiTransformer(c) => transformer_footprint(
            c.embed,
            c.encoder_layers
                .saturating_add(c.decoder_layers.saturating_mul(2)),
            c.ff_hidden,
            ("encoder_layers", c.encoder_layers),
        ),
    }
}

/// RKN and HiP-RSSM: `K` basis transitions of `4m²` dominate, then the widths.
fn rkn_footprint(m: usize, bases: usize, hidden: [usize; 3], task: Option<usize>) -> Footprint {
    use mts3_train::bounds::{product, sum};
    let basis = product(&[bases, m, m, 4]);
    let mut w: Vec<Option<u64>> = hidden.iter().map(|&h| product(&[h])).collect();
    w.push(product(&[10, m]));
    w.push(task.and_then(|t| product(&[t])).or(Some(0)));
    let (b, l) = (bases as u128, (m as u128).pow(2));
    let key = if b > l {
        ("bases", bases)
    } else {
        ("latent", m)
    };
    Footprint {
        params: basis,
        width: sum(&w),
        key,
    }
}

/// The Transformers: per layer four `embed²` projections and two `embed × ff_hidden` layers.
fn transformer_footprint(
    embed: usize,
    layers: usize,
    ff: usize,
    layers_key: (&'static str, usize),
) -> Footprint {
    use mts3_train::bounds::{product, sum};
    let per_layer = sum(&[product(&[4, embed, embed]), product(&[2, embed, ff])]);
    let key = if ff > embed.saturating_mul(layers) {
        ("ff_hidden", ff)
    } else if embed >= layers {
        ("embed", embed)
    } else {
        layers_key
    };
    Footprint {
        params: per_layer.and_then(|p| p.checked_mul(layers as u64)),
        width: sum(&[product(&[4, embed]), product(&[ff])]),
        key,
    }
}
