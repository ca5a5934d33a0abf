//! Bad input to the dynamics crate: out-of-range vehicles, friction and sub-steps, and
//! negative speeds (the kinematic model included, as documented), each an error naming
//! the field and the value.

use carpool_dynamics::simulate::{Model, SimulateOptions, simulate};
use carpool_dynamics::tire::validate_friction;
use carpool_dynamics::{DynamicsError, MAX_SUBSTEPS, Num, SimulateError, preset};

fn sedan() -> carpool_dynamics::VehicleParams {
    preset::load("sedan").unwrap()
}

#[test]
fn the_kinematic_model_rejects_negative_speeds() {
    let v = sedan();
    let opts = SimulateOptions::new(0.1);
    let inputs = [5.0, 0.0, 0.0, -2.0, 0.0, 0.0];
    let err = simulate(Model::Kinematic, &v, &[0.0; 3], &inputs, &opts).unwrap_err();
    assert!(matches!(err, SimulateError::BadElement { row: 1, col: 0, .. }), "{err:?}");
    assert!(err.to_string().contains("`inputs`[1, 0] = -2: must be >= 0"), "{err}");
    // Zero is a standing vehicle: fine.
    simulate(Model::Kinematic, &v, &[0.0; 3], &[0.0, 0.1, 0.0], &opts).unwrap();
}

#[test]
fn vehicle_fields_have_physical_ranges() {
    let mut v = sedan();
    v.mass_kg = 1e300;
    let e = v.validate().unwrap_err();
    assert!(matches!(e, DynamicsError::Range { field: "mass_kg", .. }), "{e:?}");
    assert_eq!(e.to_string(), "invalid value `mass_kg` = 1e300: must be in [0.1, 1000000] kg");
    let mut v = sedan();
    v.c_alpha_rear_n_per_rad = 1e-3;
    assert!(v.validate().unwrap_err().to_string().contains("`c_alpha_rear_n_per_rad` = 0.001"));
    // Non-positive values keep their own message.
    let mut v = sedan();
    v.lf_m = -1.0;
    assert!(v.validate().unwrap_err().to_string().contains("`lf_m` = -1: must be a finite number > 0"));
    for name in preset::names() {
        preset::load(name).unwrap().validate().unwrap();
    }
}

#[test]
fn friction_and_substeps_are_bounded() {
    for f in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-300, 11.0] {
        let e = validate_friction(f).unwrap_err().to_string();
        assert!(e.contains(&format!("`friction` = {}", Num(f))), "{e}");
    }
    validate_friction(0.01).unwrap();
    validate_friction(10.0).unwrap();
    let mut opts = SimulateOptions::new(0.1);
    opts.substeps = MAX_SUBSTEPS + 1;
    let e = simulate(Model::Dynamic, &sedan(), &[0.0; 5], &[10.0, 0.0], &opts).unwrap_err().to_string();
    assert!(e.contains("`substeps` = 10001") && e.contains("[1, 10000]"), "{e}");
}

#[test]
fn numbers_in_messages_are_short() {
    assert_eq!(Num(1e300).to_string(), "1e300");
    assert_eq!(Num(-5e-324).to_string(), "-5e-324");
    assert_eq!(Num(0.05).to_string(), "0.05");
    assert_eq!(Num(1573.0).to_string(), "1573");
    assert_eq!(Num(f64::NAN).to_string(), "NaN");
    assert_eq!(Num(0.0).to_string(), "0");
}

#[test]
fn preset_files_are_read_with_a_cap() {
    let e = preset::load("/dev/zero").unwrap_err().to_string();
    assert!(e.contains("/dev/zero") && e.contains("not a regular file"), "{e}");
}
