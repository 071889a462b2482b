//! DDIM with classifier-free guidance over the export's denoiser (`ninb.diffusion.DDIMSampler`,
//! `mode="ddim"`, `eps_from="guided"`), and the runtime's own Gaussian noise.

use crate::error::Result;
use crate::manifest::Sampler;

/// Runs the sampler from `z` (the initial noise, replaced by the final latent). `denoise(z_t, t,
/// guided)` returns the z0 prediction at timestep `t`, guided or not (`Sampler::guided`); `noise()` gives fresh standard normal noise for a
/// stochastic step (eta > 0).
pub fn ddim(
    s: &Sampler,
    z: &mut [f32],
    mut denoise: impl FnMut(&[f32], f32, bool) -> Result<Vec<f32>>,
    mut noise: impl FnMut(usize) -> Vec<f32>,
) -> Result<()> {
    let n = s.timesteps.len();
    for i in 0..n {
        let z0 = denoise(z, s.timesteps[i] as f32, s.guided[i])?;
        if i + 1 == n {
            z.copy_from_slice(&z0);
            break;
        }
        let (ab, ab_prev) = (s.alpha_bar[i], s.alpha_bar[i + 1]);
        let sigma = s.eta * ((1.0 - ab_prev) / (1.0 - ab)).sqrt() * (1.0 - ab / ab_prev).max(0.0).sqrt();
        let c_eps = (1.0 - ab_prev - sigma * sigma).max(0.0).sqrt();
        let (sab, s1mab, sab_prev) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32, ab_prev.sqrt() as f32);
        let (c_eps, sigma) = (c_eps as f32, sigma as f32);
        let fresh = if sigma > 0.0 { Some(noise(z.len())) } else { None };
        for k in 0..z.len() {
            let eps = (z[k] - sab * z0[k]) / s1mab;
            z[k] = sab_prev * z0[k] + c_eps * eps + fresh.as_ref().map_or(0.0, |e| sigma * e[k]);
        }
    }
    Ok(())
}

/// Standard normal numbers from a seed (xoshiro256** with Box-Muller). Not torch's stream:
/// the same seed gives the same runtime samples, not the Python pipeline's.
pub struct Gaussian {
    s: [u64; 4],
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new(seed: u64) -> Gaussian {
        // splitmix64 expands the seed into the generator's state
        let mut x = seed;
        let mut next = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Gaussian { s: [next(), next(), next(), next()], spare: None }
    }

    fn next_u64(&mut self) -> u64 {
        let r = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        r
    }

    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    pub fn sample(&mut self) -> f64 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let (u, v) = (self.uniform(), self.uniform());
        let r = (-2.0 * u.ln()).sqrt();
        let a = std::f64::consts::TAU * v;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }

    pub fn vector(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.sample() as f32).collect()
    }
}
