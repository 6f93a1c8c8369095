//! Inference engines: how tract prepares a model for this machine.
//!
//! The policy runtime (`crate::policy`) hands every loaded model to [`Engine::optimize`]; the
//! engine decides which graph rewrites run before tract's own optimiser. This folder owns the
//! optional convolution operators and their test reference:
//!
//! | module | what |
//! | --- | --- |
//! | [`amx`] | 3x3 convolutions (+ bias, ReLU) on AMX bf16 tiles, a tract operator and its rewrite pass |
//! | [`direct_conv`] | the exact f32 AVX-512 kernel for the few-channel first layer the AMX op declines |
//! | `reference` | float64 reference convolution for the tests of both |
//!
//! Measured speeds and errors of each engine: `docs/perf.md`.

use tract_onnx::prelude::*;

#[cfg(target_arch = "x86_64")]
pub mod amx;
#[cfg(target_arch = "x86_64")]
pub mod direct_conv;
#[cfg(all(test, target_arch = "x86_64"))]
mod reference;

/// How tract prepares a model for this machine. The default is plain tract f32.
///
/// Set in the daemon config (`[model] engine`) or with the benchmark's `--engine`; each choice is
/// measured in `docs/perf.md`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Engine {
    /// tract's own f32 kernels throughout.
    #[default]
    #[serde(rename = "f32")]
    F32,
    /// 3x3 convolutions on AMX bf16 tiles, one bf16 product per f32 product
    /// ([`amx`]), the first layer on an exact f32 direct kernel. Fastest; about 1 %
    /// error on the commands. Needs AMX-BF16.
    #[serde(rename = "amx-bf16")]
    AmxBf16,
    /// As `AmxBf16` with split operands (three bf16 products per f32 product): near-f32
    /// accuracy. Needs AMX-BF16.
    #[serde(rename = "amx-bf16x3")]
    AmxBf16x3,
}

impl Engine {
    pub const ALL: [Engine; 3] = [Engine::F32, Engine::AmxBf16, Engine::AmxBf16x3];

    pub const fn name(self) -> &'static str {
        match self {
            Engine::F32 => "f32",
            Engine::AmxBf16 => "amx-bf16",
            Engine::AmxBf16x3 => "amx-bf16x3",
        }
    }

    /// Parses an engine name (`f32`, `amx-bf16`, `amx-bf16x3`; empty for the default).
    pub fn parse(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s.is_empty() {
            return Ok(Self::default());
        }
        Self::ALL
            .into_iter()
            .find(|e| e.name() == s)
            .ok_or_else(|| {
                format!("unknown engine '{s}' (expected one of f32, amx-bf16, amx-bf16x3)")
            })
    }

    /// Whether this machine can run the engine; the reason when it cannot.
    pub fn check_available(&self) -> Result<(), String> {
        let amx = match self {
            Engine::F32 => return Ok(()),
            Engine::AmxBf16 | Engine::AmxBf16x3 => {
                #[cfg(target_arch = "x86_64")]
                {
                    amx::available()
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    false
                }
            }
        };
        if amx {
            Ok(())
        } else {
            Err(format!(
                "engine {} needs AMX-BF16, which this CPU (or kernel) does not offer",
                self.name()
            ))
        }
    }

    /// Declutters, applies the chosen rewrites and optimises `model` for this machine.
    pub(crate) fn optimize(&self, model: TypedModel) -> TractResult<TypedModel> {
        let mut model = model.into_decluttered()?;
        if *self != Engine::F32 {
            self.check_available().map_err(TractError::msg)?;
            #[cfg(target_arch = "x86_64")]
            {
                use amx::{rewrite, Precision};
                let precision = if *self == Engine::AmxBf16 {
                    Precision::Bf16
                } else {
                    Precision::Bf16x3
                };
                let (amx, direct) = rewrite(&mut model, precision)?;
                log::info!(
                    "engine {}: {amx} convolutions on AMX bf16 tiles, {direct} on the f32 direct kernel",
                    self.name()
                );
            }
        }
        model.optimize()?;
        Ok(model)
    }
}

impl core::fmt::Display for Engine {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn engine_names_round_trip_in_parse_and_serde() {
        for e in Engine::ALL {
            assert_eq!(Engine::parse(e.name()), Ok(e));
            let toml = toml::to_string(&std::collections::BTreeMap::from([("engine", e)])).unwrap();
            assert_eq!(toml.trim(), format!("engine = \"{}\"", e.name()));
        }
        assert_eq!(Engine::parse(""), Ok(Engine::F32));
        assert!(Engine::parse("f16").unwrap_err().contains("amx-bf16x3"));
    }
}
