/// One classical Runge-Kutta step of `dx/dt = f(x)` over `h`.
#[must_use]
pub fn rk4<const N: usize>(x: [f64; N], h: f64, f: impl Fn(&[f64; N]) -> [f64; N]) -> [f64; N] {
    let along = |k: &[f64; N], s: f64| -> [f64; N] { std::array::from_fn(|i| x[i] + s * k[i]) };
    let k1 = f(&x);
    let k2 = f(&along(&k1, h / 2.0));
    let k3 = f(&along(&k2, h / 2.0));
    let k4 = f(&along(&k3, h));
    std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_integrates_an_exponential_to_fourth_order() {
        // dx/dt = -x from 1 over 1 s in 10 steps: error of order h^4.
        let mut x = [1.0];
        for _ in 0..10 {
            x = rk4(x, 0.1, |x| [-x[0]]);
        }
        assert!((x[0] - (-1f64).exp()).abs() < 1e-6);
    }
}
