//! `springwatch steady --json` against an independent implementation of MODEL.md, on random
//! screens unlike the paper's (supports off the body plane, skew force lines, other masses).
//!
//! Independent: K from the potential energy U = ½ Σ k (d·u(p))² by polarisation, the complex
//! system solved as a real 12×12 one by hand-written Gaussian elimination.

use std::process::Command;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

struct Screen {
    mass: f64,
    inertia: [f64; 3],
    pos: [[f64; 3]; 4],
    k: [[f64; 3]; 4],
    force: f64,
    speed: f64,
    beta_deg: [f64; 3],
    point: [f64; 3],
    alpha: f64,
    beta: f64,
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Displacement of body point p for q = [t; ω] (small rotations).
fn displacement(q: &[f64; 6], p: [f64; 3]) -> [f64; 3] {
    let w = cross([q[3], q[4], q[5]], p);
    [q[0] + w[0], q[1] + w[1], q[2] + w[2]]
}

fn energy(s: &Screen, q: &[f64; 6]) -> f64 {
    let mut u = 0.0;
    for i in 0..4 {
        let d = displacement(q, s.pos[i]);
        for a in 0..3 {
            u += 0.5 * s.k[i][a] * d[a] * d[a];
        }
    }
    u
}

fn stiffness(s: &Screen) -> [[f64; 6]; 6] {
    let unit = |a: usize| {
        let mut q = [0.0; 6];
        q[a] = 1.0;
        q
    };
    let mut k = [[0.0; 6]; 6];
    for a in 0..6 {
        for b in 0..6 {
            let mut qab = unit(a);
            qab[b] += 1.0;
            // U(ea + eb) = ½(Kaa + 2Kab + Kbb) for a quadratic form.
            k[a][b] = if a == b {
                2.0 * energy(s, &unit(a))
            } else {
                energy(s, &qab) - energy(s, &unit(a)) - energy(s, &unit(b))
            };
        }
    }
    k
}

fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let piv = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .expect("rows");
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..n {
            let f = a[r][col] / a[col][col];
            for c in col..n {
                a[r][c] -= f * a[col][c];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x
}

/// DOF amplitudes and support amplitudes, independently.
fn reference(s: &Screen) -> ([f64; 6], [[f64; 3]; 4]) {
    let k = stiffness(s);
    let m = [s.mass, s.mass, s.mass, s.inertia[0], s.inertia[1], s.inertia[2]];
    let w = s.speed;
    let dir: Vec<f64> = s.beta_deg.iter().map(|b| b.to_radians().cos()).collect();
    let fv = [s.force * dir[0], s.force * dir[1], s.force * dir[2]];
    let mo = cross(s.point, fv);
    let f = [fv[0], fv[1], fv[2], mo[0], mo[1], mo[2]];
    // (K − ω²M + iωC) Q = F with C = αM + βK, as [[A, −B], [B, A]] [Qr; Qi] = [F; 0].
    let mut big = vec![vec![0.0; 12]; 12];
    for r in 0..6 {
        for c in 0..6 {
            let mrc = if r == c { m[r] } else { 0.0 };
            let a = k[r][c] - w * w * mrc;
            let b = w * (s.alpha * mrc + s.beta * k[r][c]);
            big[r][c] = a;
            big[r][c + 6] = -b;
            big[r + 6][c] = b;
            big[r + 6][c + 6] = a;
        }
    }
    let mut rhs = vec![0.0; 12];
    rhs[..6].copy_from_slice(&f);
    let x = solve(big, rhs);
    let qr: [f64; 6] = std::array::from_fn(|i| x[i]);
    let qi: [f64; 6] = std::array::from_fn(|i| x[i + 6]);
    let dof = std::array::from_fn(|i| qr[i].hypot(qi[i]));
    let sup = std::array::from_fn(|i| {
        let ur = displacement(&qr, s.pos[i]);
        let ui = displacement(&qi, s.pos[i]);
        std::array::from_fn(|a| ur[a].hypot(ui[a]))
    });
    (dof, sup)
}

fn toml_of(s: &Screen) -> String {
    let mut t = format!("[body]\nmass_kg = {}\ninertia_kg_m2 = {:?}\n", s.mass, s.inertia);
    for i in 0..4 {
        t += &format!(
            "[[support]]\nposition_m = {:?}\nstiffness_n_per_m = {:?}\n",
            s.pos[i], s.k[i]
        );
    }
    t += &format!(
        "[exciter]\nforce_n = {}\nspeed_rad_s = {}\ndirection_deg = {:?}\npoint_m = {:?}\n[damping]\nalpha = {}\nbeta = {}\n",
        s.force, s.speed, s.beta_deg, s.point, s.alpha, s.beta
    );
    t
}

fn random_screen(r: &mut Lcg) -> Screen {
    Screen {
        mass: r.range(3e3, 6e4),
        inertia: [r.range(5e3, 2e5), r.range(5e3, 2e5), r.range(5e3, 2e5)],
        pos: std::array::from_fn(|_| [r.range(-3.5, 3.5), r.range(-1.2, 0.3), r.range(-2.5, 2.5)]),
        k: std::array::from_fn(|_| [r.range(1e5, 2e6), r.range(3e5, 4e6), r.range(1e5, 2e6)]),
        force: r.range(1e5, 3e6),
        speed: r.range(40.0, 160.0),
        beta_deg: [r.range(20.0, 70.0), r.range(20.0, 70.0), r.range(60.0, 120.0)],
        point: [r.range(-0.5, 0.5), r.range(-0.5, 0.5), r.range(-0.5, 0.5)],
        alpha: r.range(0.0, 0.05),
        beta: r.range(0.0005, 0.03),
    }
}

fn json_f64(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or_else(|| panic!("no number at {path:?} in {v}"))
}

#[test]
fn steady_json_agrees_with_an_independent_implementation() {
    let dir = std::env::temp_dir().join(format!("springwatch-steady-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let mut rng = Lcg(20261214);
    for case in 0..24 {
        let s = random_screen(&mut rng);
        let path = dir.join(format!("screen{case}.toml"));
        std::fs::write(&path, toml_of(&s)).expect("write");
        let out = Command::new(env!("CARGO_BIN_EXE_springwatch"))
            .args(["steady", "--json", "--screen"])
            .arg(&path)
            .output()
            .expect("run springwatch");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).expect("utf8");
        let v: serde_json::Value = serde_json::from_str(text.trim()).expect("one JSON object");
        let (dof, sup) = reference(&s);
        let names = ["x", "y", "z", "gamma", "phi", "theta"];
        let scale_t = dof[..3].iter().cloned().fold(0.0, f64::max);
        let scale_r = dof[3..].iter().cloned().fold(0.0, f64::max);
        for (d, name) in names.iter().enumerate() {
            let got = json_f64(&v, &["dof", name]);
            let floor = 1e-9 * if d < 3 { scale_t } else { scale_r };
            assert!(
                (got - dof[d]).abs() <= 1e-3 * dof[d] + floor,
                "case {case} {name}: {got} vs {}",
                dof[d]
            );
        }
        let supports = v["supports"].as_array().expect("supports array");
        assert_eq!(supports.len(), 4);
        for i in 0..4 {
            for (a, axis) in ["x", "y", "z"].iter().enumerate() {
                let got = supports[i][axis].as_f64().expect("number");
                assert!(
                    (got - sup[i][a]).abs() <= 1e-3 * sup[i][a] + 1e-9 * scale_t,
                    "case {case} support {} {axis}: {got} vs {}",
                    i + 1,
                    sup[i][a]
                );
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn steady_applies_spring_factors_and_rejects_bad_ones() {
    let bin = env!("CARGO_BIN_EXE_springwatch");
    let run = |args: &[&str]| Command::new(bin).args(args).output().expect("run");
    let healthy = run(&["steady", "--json"]);
    let failed = run(&["steady", "--json", "--spring", "k1y=0.7"]);
    let y = |o: &std::process::Output| {
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
        (json_f64(&v, &["dof", "y"]), json_f64(&v, &["dof", "gamma"]))
    };
    let (y0, g0) = y(&healthy);
    let (y1, g1) = y(&failed);
    assert!(
        (y0 - 7.960e-3).abs() < 1e-5 && (y1 - 7.943e-3).abs() < 1e-5,
        "{y0} {y1}"
    );
    assert!(g0 == 0.0 && (g1 - 3.68e-5).abs() < 1e-7, "{g0} {g1}");
    for bad in ["k9y=0.5", "k1y", "k1y=-1", "k1y=abc"] {
        let o = run(&["steady", "--spring", bad]);
        assert!(!o.status.success(), "{bad} accepted");
        assert!(
            !String::from_utf8_lossy(&o.stderr).contains("panicked"),
            "{bad} panicked"
        );
    }
}
