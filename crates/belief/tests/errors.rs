//! Bad input gets a typed error, never a panic or a silent NaN.

use mts3_belief::*;

#[test]
fn constructors_reject_invalid_values() {
    let m = 2;
    let mean = vec![0.0; 4];
    assert!(matches!(
        Belief::new(mean.clone(), vec![1.0, 1.0, 1.0, 1.0, 0.0, f64::NAN], m),
        Err(BeliefError::NonFinite { index: 5, .. })
    ));
    assert!(matches!(
        Belief::new(mean.clone(), vec![1.0, -1.0, 1.0, 1.0, 0.0, 0.0], m),
        Err(BeliefError::NotPositiveDefinite { row: 0, dim: 1, .. })
    ));
    // σu σl − σs² = 1 − 4 < 0.
    let err = Belief::new(mean.clone(), vec![1.0, 1.0, 1.0, 1.0, 2.0, 0.0], m).unwrap_err();
    assert!(matches!(
        err,
        BeliefError::NotPositiveDefinite { dim: 0, .. }
    ));
    assert!(err.to_string().contains("not positive definite"), "{err}");
    assert!(matches!(
        DiagGaussian::new(vec![0.0, 1.0], vec![1.0, 0.0]),
        Err(BeliefError::NonPositiveVariance { index: 1, .. })
    ));
    assert!(matches!(
        Belief::<f32>::isotropic(0, 3, 0.0, 1.0, 0.0),
        Err(BeliefError::Empty { .. })
    ));
}

#[test]
fn operations_reject_wrong_shapes() {
    let m = 3;
    let prior = Belief::<f32>::isotropic(2, m, 0.0, 1.0, 0.0).unwrap();
    let mut post = Belief::<f32>::zeros(prior.shape());
    let obs = vec![0.0f32; 2 * m];
    let bad = vec![1.0f32; 2 * m - 1];
    assert!(matches!(
        observation_update(prior.view(), &obs, &bad, None, post.view_mut()),
        Err(BeliefError::Shape {
            expected: 6,
            got: 5,
            ..
        })
    ));
    assert!(matches!(
        observation_update(prior.view(), &obs, &obs, Some(&[true]), post.view_mut()),
        Err(BeliefError::Shape { .. })
    ));
    // A set whose length is not B·N·m.
    assert!(matches!(
        set_update(prior.view(), &bad, &bad, None, post.view_mut()),
        Err(BeliefError::Ragged { .. })
    ));
    assert!(matches!(
        BeliefRef::new(&[0.0f32; 5], &[1.0; 6], 1),
        Err(BeliefError::Ragged { .. })
    ));
    assert!(matches!(
        FactorizedTransition::<f32>::new(&[0.0; 5], 1),
        Err(BeliefError::Shape { .. })
    ));
    assert!(matches!(
        FactorizedTransition::<f64>::new(&[0.0, 1.0, f64::INFINITY, 0.0], 1),
        Err(BeliefError::NonFinite { .. })
    ));
    let a = FactorizedTransition::<f32>::identity(m).unwrap();
    let small = FactorizedTransition::<f32>::identity(m - 1).unwrap();
    let control = vec![0.0f32; 2 * 2 * m];
    let noise = vec![0.1f32; 2 * m];
    assert!(matches!(
        task_conditional_predict(
            prior.view(),
            &control,
            prior.view(),
            &noise,
            &a,
            &small,
            post.view_mut()
        ),
        Err(BeliefError::Shape { .. })
    ));
    assert!(matches!(
        task_conditional_predict(
            prior.view(),
            &control,
            prior.view(),
            &noise[..m],
            &a,
            &a,
            post.view_mut()
        ),
        Err(BeliefError::Shape { .. })
    ));
    assert!(check_variances("r", &[1.0f32, 0.0]).is_err());
    assert!(check_finite("w", &[1.0f32, f32::NAN]).is_err());
}

#[test]
fn empty_set_returns_prior() {
    let prior = Belief::<f64>::isotropic(3, 2, 0.5, 2.0, 0.3).unwrap();
    let mut post = Belief::zeros(prior.shape());
    set_update(prior.view(), &[], &[], None, post.view_mut()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(post, prior);
}
