//! Dual numbers (`carpool_dynamics::dual`): the derivatives of the elementary functions,
//! and a value part with the plain computation's bits.

use carpool_dynamics::Real;
use carpool_dynamics::dual::Dual;
use carpool_dynamics::math::{atan, sin_cos, tan};

type D = Dual<f64, 1>;

#[test]
fn derivatives_of_elementary_functions() {
    for x in [-2.5, -0.7, -0.05, 0.0, 0.03, 0.4, 1.3, 3.0] {
        let d = D::seed(x, 0);
        let (s, c) = sin_cos(d);
        assert!((s.eps[0] - x.cos()).abs() < 1e-15, "sin' at {x}");
        assert!((c.eps[0] + x.sin()).abs() < 1e-15, "cos' at {x}");
        let a = atan(d);
        assert!((a.eps[0] - 1.0 / (1.0 + x * x)).abs() < 1e-15, "atan' at {x}");
        if x.abs() < 1.5 {
            let t = tan(d);
            let sec2 = 1.0 / (x.cos() * x.cos());
            assert!((t.eps[0] - sec2).abs() < 1e-14 * sec2, "tan' at {x}");
        }
        let q = (d * d + D::splat(1.0)).sqrt() / (D::splat(2.0) - d * D::splat(0.1));
        let f = |x: f64| (x * x + 1.0).sqrt() / (2.0 - 0.1 * x);
        let fd = (f(x + 1e-6) - f(x - 1e-6)) / 2e-6;
        assert!((q.eps[0] - fd).abs() < 1e-8, "quotient' at {x}: {} vs {fd}", q.eps[0]);
    }
}

#[test]
fn value_part_has_the_plain_bits() {
    for x in [-2.5f64, -0.05, 0.0, 0.4, 1.3, 30.0] {
        let d = D::seed(x, 0);
        assert_eq!(atan(d).re.to_bits(), atan(x).to_bits());
        assert_eq!(sin_cos(d).0.re.to_bits(), sin_cos(x).0.to_bits());
        assert_eq!((d / (d + D::splat(3.0))).re.to_bits(), (x / (x + 3.0)).to_bits());
    }
}
