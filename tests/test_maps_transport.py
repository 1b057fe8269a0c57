import numpy as np
from _maps_common import wave_problem


def test_every_residual_method_through_policy_transport(tmp_path):
    from ptcore import PolicyTransport

    x, y, q = wave_problem(n=25, seed=5)
    target = x + y
    options = {"svgp": dict(n_inducing=15, n_iter=20), "lwt": {}, "enn": dict(n_models=2, hidden=(8,), n_epochs=50)}
    for method, opts in options.items():
        tp = PolicyTransport(method=method, seed=0, **opts).fit(x, target)
        out = tp.transport(q, velocities=np.ones_like(q))
        assert out.positions.shape == q.shape and out.velocity_var.shape == q.shape
        path = tp.save(tmp_path / method)
        back = PolicyTransport.load(path)
        np.testing.assert_array_equal(back.predict(q), tp.predict(q))
        np.testing.assert_array_equal(back.jacobian(q), tp.jacobian(q))
        np.testing.assert_array_equal(back.sample(q, 3, seed=1), tp.sample(q, 3, seed=1))
