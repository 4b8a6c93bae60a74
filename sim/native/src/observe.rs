//! PICO's observation channels (sim/observe.py is the reference this is tested against):
//! for each agent, a (4, fov, fov) window centred on it with 0 the agents, 1 its own goal,
//! 2 the goals of the agents it sees (clamped onto the window border), 3 obstacles (out of
//! the map counts as one). Writes only the ones into a zero-filled float32 buffer.

pub const AGENTS: usize = 0;
pub const OWN_GOAL: usize = 1;
pub const AGENT_GOALS: usize = 2;
pub const OBSTACLES: usize = 3;

/// grid (B*H*W, nonzero = obstacle), pos / goals (B*N*2, row col), out (B*N*4*fov*fov) zeros.
/// The agent and obstacle channels are row copies out of padded float planes of each map.
#[allow(clippy::too_many_arguments)]
pub fn fill(grid: &[u8], pos: &[i64], goals: &[i64], b: usize, h: usize, w: usize, n: usize, fov: usize,
            out: &mut [f32]) {
    let r = fov / 2;
    let ri = r as i64;
    let cells = fov * fov;
    let per_agent = 4 * cells;
    let (ph, pw) = (h + 2 * r, w + 2 * r);
    let mut obstacles = vec![1.0f32; ph * pw];
    let mut agents = vec![0.0f32; ph * pw];
    for e in 0..b {
        let g = &grid[e * h * w..(e + 1) * h * w];
        let p = &pos[e * n * 2..(e + 1) * n * 2];
        let q = &goals[e * n * 2..(e + 1) * n * 2];
        for row in 0..h {
            for col in 0..w {
                obstacles[(row + r) * pw + col + r] = if g[row * w + col] != 0 { 1.0 } else { 0.0 };
            }
        }
        agents.iter_mut().for_each(|x| *x = 0.0);
        for i in 0..n {
            agents[(p[2 * i] as usize + r) * pw + p[2 * i + 1] as usize + r] = 1.0;
        }
        for i in 0..n {
            let (pr, pc) = (p[2 * i], p[2 * i + 1]);
            let o = &mut out[(e * n + i) * per_agent..(e * n + i + 1) * per_agent];
            // window row k of the agent = padded row pr + k, columns pc .. pc + fov
            for k in 0..fov {
                let at = (pr as usize + k) * pw + pc as usize;
                o[AGENTS * cells + k * fov..AGENTS * cells + (k + 1) * fov].copy_from_slice(&agents[at..at + fov]);
                o[OBSTACLES * cells + k * fov..OBSTACLES * cells + (k + 1) * fov]
                    .copy_from_slice(&obstacles[at..at + fov]);
            }
            let (dr, dc) = (q[2 * i] - pr, q[2 * i + 1] - pc);
            if dr.abs() <= ri && dc.abs() <= ri {
                o[OWN_GOAL * cells + ((dr + ri) * fov as i64 + dc + ri) as usize] = 1.0;
            }
            for j in 0..n {
                if j == i || (p[2 * j] - pr).abs() > ri || (p[2 * j + 1] - pc).abs() > ri {
                    continue;
                }
                let gr = (q[2 * j] - pr).clamp(-ri, ri) + ri;
                let gc = (q[2 * j + 1] - pc).clamp(-ri, ri) + ri;
                o[AGENT_GOALS * cells + (gr * fov as i64 + gc) as usize] = 1.0;
            }
        }
    }
}
