//! minenav's WGS-84 ↔ ENU agrees with pymap3d to 1 mm over ±50 km (fixture written by
//! tests/python/pymap3d_fixture.py; CI checks the fixture against pymap3d itself).

use minenav::earth::{EnuFrame, Geodetic};
use nalgebra::Vector3;

#[test]
fn enu_agrees_with_pymap3d_to_a_millimetre() {
    let text = include_str!("data/pymap3d_enu.csv");
    let mut n = 0;
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|s| s.parse().unwrap()).collect();
        let frame = EnuFrame::new(Geodetic::from_degrees(v[0], v[1], v[2]));
        let point = Geodetic::from_degrees(v[3], v[4], v[5]);
        let enu_ref = Vector3::new(v[6], v[7], v[8]);
        let enu = frame.to_enu(&point);
        assert!(
            (enu - enu_ref).norm() < 1e-3,
            "line {}: {enu:?} vs pymap3d {enu_ref:?}",
            n + 2
        );
        let back = frame.to_geodetic(&enu_ref);
        let back_err = frame.to_enu(&back) - enu_ref;
        assert!(
            back_err.norm() < 1e-3,
            "line {}: reverse {back_err:?}",
            n + 2
        );
        // The geodetic values themselves: 1 mm ≈ 9e-9° of latitude.
        assert!(
            (back.lat_deg() - v[3]).abs() < 1e-8 && (back.h - v[5]).abs() < 1e-3,
            "line {}",
            n + 2
        );
        n += 1;
    }
    assert_eq!(n, 400);
}
