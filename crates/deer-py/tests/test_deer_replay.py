"""deer_replay against independent references: PER's and DEER's probabilities and weights against
the papers' equations in float64 numpy, sampling frequencies against those probabilities
(chi-square), the detector against the `deer detect` command (the Rust trainer's own code path),
exact resumption from a saved state, and bad input refused naming the argument.

Run by tests/python.rs (`cargo test`), which builds the wheel; by hand:
    DEER_BIN=target/release/deer python -m unittest discover -s crates/deer-py/tests
"""

import copy
import json
import math
import os
import pickle
import subprocess
import tempfile
import unittest

import numpy as np

import deer_replay as dr


def fill(buf, n, obs_dim, act_dim, step0=0):
    """n transitions whose fields all encode their index i (obs = i, action = -i, reward = i)."""
    i = np.arange(n, dtype=np.float32)
    obs = np.repeat(i[:, None], obs_dim, axis=1)
    act = -np.repeat(i[:, None], act_dim, axis=1)
    ids = []
    for k in range(n):  # one env step each, so each transition has its own step
        ids.extend(buf.add(obs[k], act[k], i[k], obs[k] + 0.5, k % 7 == 0, step=step0 + k))
    return ids


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


class Basics(unittest.TestCase):
    def test_a_batch_holds_the_transitions_its_ids_name(self):
        buf = dr.ReplayBuffer(50, obs_dim=3, act_dim=2, sampler="uniform", seed=1)
        fill(buf, 80, 3, 2)  # wraps: ids 30..79 held
        self.assertEqual(len(buf), 50)
        b = buf.sample(40)
        self.assertEqual(b["obs"].shape, (40, 3))
        self.assertEqual(b["obs"].dtype, np.float32)
        self.assertEqual(b["action"].shape, (40, 2))
        self.assertEqual(b["index"].dtype, np.uint64)
        ids = b["index"].astype(np.int64)
        self.assertTrue(np.all((ids >= 30) & (ids < 80)))
        np.testing.assert_array_equal(b["reward"], ids.astype(np.float32))
        np.testing.assert_array_equal(b["obs"][:, 0], ids.astype(np.float32))
        np.testing.assert_array_equal(b["next_obs"][:, 1], ids.astype(np.float32) + 0.5)
        np.testing.assert_array_equal(b["action"][:, 1], -ids.astype(np.float32))
        np.testing.assert_array_equal(b["done"], (ids % 7 == 0).astype(np.float32))
        np.testing.assert_array_equal(b["weight"], np.ones(40, np.float32))
        self.assertEqual(b["critic_loss"], "mse")

    def test_a_batch_of_transitions_goes_in_at_once(self):
        buf = dr.ReplayBuffer(100, obs_dim=2, act_dim=1, seed=0)
        o = np.zeros((5, 2))
        r = buf.add(o, np.zeros((5, 1)), np.arange(5), o, np.zeros(5, bool))
        self.assertEqual(r, range(0, 5))
        self.assertEqual(buf.ids().tolist(), [0, 1, 2, 3, 4])

    def test_la3p_gives_its_three_batches(self):
        buf = dr.ReplayBuffer(100, obs_dim=2, act_dim=1, sampler="la3p", seed=0)
        fill(buf, 100, 2, 1)
        bs = buf.sample_batches(32)
        self.assertEqual(len(bs), 3)
        with self.assertRaisesRegex(ValueError, "sample_batches"):
            buf.sample(32)


class Per(unittest.TestCase):
    def setUp(self):
        self.alpha, self.beta, self.eps = 0.6, 0.4, 1e-6
        self.buf = dr.ReplayBuffer(
            200, 2, 1, sampler="per", seed=3,
            per={"alpha": self.alpha, "beta_start": self.beta, "beta_end": self.beta, "eps": self.eps},
        )
        fill(self.buf, 200, 2, 1)
        rng = np.random.default_rng(0)
        self.td = rng.exponential(1.0, 200).astype(np.float32)
        self.buf.update_priorities(np.arange(200), self.td)

    def reference(self):
        """Eq. 17 of the PER paper: P(k) = p_k^alpha / sum p^alpha, p_k = |TD_k| + eps."""
        leaf = (self.td.astype(np.float64) + self.eps) ** self.alpha
        return leaf / leaf.sum()

    def test_probabilities_follow_eq17(self):
        np.testing.assert_allclose(self.buf.probabilities(), self.reference(), rtol=1e-12)

    def test_draws_follow_the_probabilities(self):
        counts = np.zeros(200)
        for _ in range(400):
            b = self.buf.sample(100)
            np.add.at(counts, b["index"].astype(np.int64), 1)
        expected = self.reference() * counts.sum()
        chi2 = ((counts - expected) ** 2 / expected).sum()
        # 199 degrees of freedom: the 0.999 quantile is about 267 (stratified draws give less)
        self.assertLess(chi2, 267.0)

    def test_weights_follow_eq18_normalised_by_the_batch_max(self):
        p = self.reference()
        b = self.buf.sample(64)
        k = b["index"].astype(np.int64)
        w = (len(p) * p[k]) ** -self.beta
        np.testing.assert_allclose(b["weight"], w / w.max(), rtol=1e-5)


class Deer(unittest.TestCase):
    """DEER's priorities (Eqs. 15-16, then Eq. 17's alpha) against the equations in float64."""

    def reference(self, td, doe, steps, boundary, score, eps, alpha):
        s = min(max(score / math.log(2.0), 0.0), 1.0)
        pre = 2.0 * sigmoid(-np.abs(doe))
        post = s * (2.0 * sigmoid(doe) - 1.0) + (1.0 - s) * (2.0 * sigmoid(np.abs(td)) - 1.0)
        p = np.where(steps <= boundary, pre, post) + eps
        leaf = p ** alpha
        return leaf / leaf.sum()

    def test_priorities_follow_eqs_15_and_16(self):
        buf = dr.ReplayBuffer(300, 2, 1, sampler="deer", seed=0, per={"alpha": 0.4})
        fill(buf, 300, 2, 1, step0=1000)
        rng = np.random.default_rng(1)
        td = rng.exponential(2.0, 300).astype(np.float32)
        doe = rng.exponential(1.0, 300).astype(np.float32)
        n = buf.update_deer_priorities(np.arange(300), td, doe, boundary=1199, score=0.3, eps=1e-6)
        self.assertEqual(n, 300)
        steps = np.arange(1000, 1300)
        ref = self.reference(td.astype(np.float64), doe.astype(np.float64), steps, 1199, 0.3, 1e-6, 0.4)
        np.testing.assert_allclose(buf.probabilities(), ref, rtol=1e-9)

    def test_before_any_change_point_the_priority_is_td(self):
        buf = dr.ReplayBuffer(50, 2, 1, sampler="deer", seed=0, per={"alpha": 0.5})
        fill(buf, 50, 2, 1)
        td = np.linspace(0.1, 5.0, 50).astype(np.float32)
        buf.update_deer_priorities(np.arange(50), td, np.zeros(50), boundary=None, eps=1e-6)
        leaf = (td.astype(np.float64) + 1e-6) ** 0.5
        np.testing.assert_allclose(buf.probabilities(), leaf / leaf.sum(), rtol=1e-9)

    def test_the_mechanism_control_draws_deers_post_change_share_uniformly(self):
        buf = dr.ReplayBuffer(400, 2, 1, sampler="deer-flat", seed=5, per={"alpha": 0.4})
        fill(buf, 400, 2, 1)
        rng = np.random.default_rng(2)
        td = rng.exponential(3.0, 400).astype(np.float32)
        doe = rng.exponential(0.2, 400).astype(np.float32)
        buf.update_deer_priorities(np.arange(400), td, doe, boundary=299, score=0.5)
        ref = self.reference(td.astype(np.float64), doe.astype(np.float64), np.arange(400), 299, 0.5, 1e-6, 0.4)
        q = ref[300:].sum()
        post = [np.mean(buf.sample(100)["index"].astype(np.int64) > 299) for _ in range(200)]
        self.assertAlmostEqual(float(np.mean(post)), q, delta=0.011)
        self.assertGreater(abs(q - 0.25), 0.05)  # differs from the buffer's share

    def test_a_whole_buffer_refresh_sets_every_priority_by_the_rule(self):
        # a wrapped ring (ids 100..399 held) read in uneven chunks: the priorities are Eqs. 15-16
        # of each transition's own fields, as if set one call for all
        buf = dr.ReplayBuffer(300, 2, 1, sampler="deer", seed=0, per={"alpha": 0.4})
        fill(buf, 400, 2, 1, step0=1000)
        seen = []

        def critics(b):  # a stand-in for the trainer's two critics, from the transitions alone
            seen.append(b["index"])
            np.testing.assert_array_equal(b["obs"][:, 0], b["index"].astype(np.float32))
            return b["reward"] * 0.01, b["obs"][:, 1] * 0.002

        n = buf.refresh_deer_priorities(critics, boundary=1249, score=0.4, chunk=77)
        self.assertEqual(n, 300)
        ids = np.concatenate(seen)
        self.assertEqual(sorted(ids.tolist()), list(range(100, 400)))
        i = buf.ids().astype(np.float64)
        ref = self.reference(i * 0.01, i * 0.002, 1000 + i, 1249, 0.4, 1e-6, 0.4)
        np.testing.assert_allclose(buf.probabilities(), ref, rtol=1e-6)
        with self.assertRaisesRegex(ValueError, "id 5 is not held"):
            buf.get([5])

    def test_the_critic_ring_keeps_the_copy_at_the_change_point(self):
        ring = dr.CriticRing(window=100, score_every=25)
        critic = {"w": np.zeros(3)}
        for t in range(0, 501):
            critic["w"][:] = t  # the live critic moves on every step
            ring.record(t, critic)
        self.assertEqual(len(ring), 6)  # ceil(100 / 25) + 2
        k, snap = ring.at_or_before(430)
        self.assertEqual(k, 425)
        np.testing.assert_array_equal(snap["w"], 425.0)  # a copy, not the live critic
        self.assertEqual(ring.at_or_before(10)[0], 375)  # older than any held: the oldest
        self.assertIsNone(dr.CriticRing().at_or_before(0))

    def test_deer_feedback_needs_a_deer_sampler(self):
        buf = dr.ReplayBuffer(10, 1, 1, sampler="per")
        fill(buf, 10, 1, 1)
        with self.assertRaisesRegex(ValueError, "needs a DEER sampler"):
            buf.update_deer_priorities([0], [1.0], [1.0], boundary=3)


class State(unittest.TestCase):
    def test_a_loaded_state_resumes_the_draws_exactly(self):
        a = dr.ReplayBuffer(64, 3, 2, sampler="per", seed=9)
        fill(a, 100, 3, 2)
        for _ in range(5):
            b = a.sample(16)
            a.update_priorities(b["index"], np.abs(b["reward"]) % 3)
        state = a.state_dict()
        b = dr.ReplayBuffer.from_state_dict(state)
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "replay.bin")
            a.save(path)
            c = dr.ReplayBuffer.load(path)
        self.assertEqual(b.config, a.config)
        for _ in range(3):
            xa, xb, xc = a.sample(16, 0.5), b.sample(16, 0.5), c.sample(16, 0.5)
            for key in ("index", "weight", "obs", "reward"):
                np.testing.assert_array_equal(xa[key], xb[key])
                np.testing.assert_array_equal(xa[key], xc[key])

    def test_a_corrupt_state_is_refused(self):
        a = dr.ReplayBuffer(8, 1, 1)
        fill(a, 8, 1, 1)
        s = bytearray(a.state_dict())
        s[len(s) // 2] ^= 0xFF
        with self.assertRaisesRegex(ValueError, "corrupt"):
            a.load_state_dict(bytes(s))


class BadInput(unittest.TestCase):
    def test_an_unknown_sampler_names_the_valid_ones(self):
        with self.assertRaisesRegex(ValueError, "sampler: 'prr' is not one of uniform, per"):
            dr.ReplayBuffer(10, 1, 1, sampler="prr")

    def test_an_unknown_setting_names_the_field_and_the_valid_ones(self):
        with self.assertRaisesRegex(ValueError, "unknown field `alfa`, expected one of `alpha`"):
            dr.ReplayBuffer(10, 1, 1, sampler="per", per={"alfa": 0.5})

    def test_an_invalid_value_names_the_key(self):
        with self.assertRaisesRegex(ValueError, r"replay.per.alpha = 1.5 must be in \(0, 1\]"):
            dr.ReplayBuffer(10, 1, 1, sampler="per", per={"alpha": 1.5})

    def test_a_wrong_shape_names_the_argument(self):
        buf = dr.ReplayBuffer(10, 3, 2)
        with self.assertRaisesRegex(ValueError, r"action: expected shape \(n, 2\)"):
            buf.add(np.zeros(3), np.zeros(3), 0.0, np.zeros(3), False)
        with self.assertRaisesRegex(ValueError, "reward: 1 rows for 2 observations"):
            buf.add(np.zeros((2, 3)), np.zeros((2, 2)), [0.0], np.zeros((2, 3)), [False, False])

    def test_sampling_an_empty_buffer_says_so(self):
        with self.assertRaisesRegex(ValueError, "empty replay buffer"):
            dr.ReplayBuffer(10, 1, 1).sample(4)

    def test_feedback_must_be_finite(self):
        buf = dr.ReplayBuffer(10, 1, 1, sampler="per")
        fill(buf, 10, 1, 1)
        with self.assertRaisesRegex(ValueError, "must be finite"):
            buf.update_priorities([0, 1], [1.0, float("nan")])

    def test_an_unknown_detector_setting_is_refused(self):
        with self.assertRaisesRegex(ValueError, "unknown field `windw`"):
            dr.ChangeDetector(windw=10)


class FourthProbe(unittest.TestCase):
    """The fourth hostile probe's Python cases (docs/testing.md): each failed before its mend."""

    def test_a_detector_state_is_checked_like_the_constructor(self):  # item 9
        good = json.loads(dr.ChangeDetector(window=100, segments=10).state_dict())
        for key, bad, msg in (("hidden", [100000, 100000], "memory|budget|GiB"), ("window", 0, "window"),
                              ("segments", 1, "segments"), ("quantiles", 10**6, "quantiles"),
                              ("threshold", -1.0, "threshold"), ("threshold", 5.0, "threshold"),
                              ("score_every", 0, "score_every")):
            s = json.loads(json.dumps(good))
            s["cfg"][key] = bad
            with self.assertRaisesRegex(ValueError, msg, msg=key):
                dr.ChangeDetector.from_state_dict(json.dumps(s))
        s = dr.ChangeDetector(window=100, segments=10, score_every=50)
        s.push(np.ones(30))
        state = json.loads(s.state_dict())
        state["recent"][3] = _nan_bits()
        with self.assertRaisesRegex(ValueError, "not finite"):
            dr.ChangeDetector.from_state_dict(json.dumps(state))

    def test_load_state_dict_is_strict(self):  # item 11
        a = dr.ReplayBuffer(10, 3, 1, sampler="per")
        fill(a, 4, 3, 1)
        b = dr.ReplayBuffer(100, 5, 1, sampler="deer")
        with self.assertRaisesRegex(ValueError, "another buffer.*capacity: 100 here, 10 in the state.*obs_dim: 5 here, 3"):
            b.load_state_dict(a.state_dict())
        self.assertEqual((b.sampler, b.obs_dim, b.config["capacity"]), ("deer", 5, 100))
        d = dr.ChangeDetector(window=500, segments=10)
        with self.assertRaisesRegex(ValueError, "another detector.*window: 500 here, 100 in the state"):
            d.load_state_dict(dr.ChangeDetector(window=100, segments=10).state_dict())
        self.assertEqual(d.config["window"], 500)

    def test_ids_are_integers_that_were_inserted(self):  # item 12
        buf = dr.ReplayBuffer(10, 1, 1, sampler="per")
        fill(buf, 5, 1, 1)
        for bad in ([1.7], [True, False], [[1, 2], [3, 4]], ["1"]):
            with self.assertRaisesRegex(TypeError, "integer ids", msg=repr(bad)):
                buf.get(bad)
        with self.assertRaisesRegex(ValueError, "negative"):
            buf.update_priorities(np.array([-1], dtype=np.int64), [1.0])
        for never in (7, 2**64 - 1):
            with self.assertRaisesRegex(ValueError, f"id {never} was never inserted"):
                buf.update_priorities(np.array([never], dtype=np.uint64), [1.0])

    def test_add_takes_finite_data_and_real_flags(self):  # item 13
        buf = dr.ReplayBuffer(10, 2, 1)
        o, a = np.zeros(2), np.zeros(1)
        for name, args in (("obs", ([np.nan, 0], a, 0.0, o, False)), ("action", (o, [np.inf], 0.0, o, False)),
                           ("reward", (o, a, np.nan, o, False)), ("next_obs", (o, a, 0.0, [0, -np.inf], False))):
            with self.assertRaisesRegex(ValueError, rf"{name}: .* at flat position \d must be finite"):
                buf.add(*args)
        for done in ("False", 0.5, np.nan):
            with self.assertRaisesRegex(TypeError, "done: expected booleans"):
                buf.add(o, a, 0.0, o, done)
        with self.assertRaisesRegex(ValueError, "done: integer flags must be 0 or 1"):
            buf.add(o, a, 0.0, o, 2)
        with self.assertRaisesRegex(TypeError, "obs: expected real numbers, got dtype complex"):
            buf.add(np.array([1 + 2j, 0]), a, 0.0, o, False)
        with self.assertRaisesRegex(ValueError, r"reward: expected shape \(n,\)"):
            buf.add(o, a, np.zeros((1, 2, 1)), o, False)
        with self.assertRaisesRegex(TypeError, "step: expected an integer"):
            buf.add(o, a, 0.0, o, False, step=3.7)
        with self.assertRaisesRegex(TypeError, "capacity: expected an integer"):
            dr.ReplayBuffer(10.9, 2, 1)
        buf.add(o, a, 0.0, o, 1)
        self.assertEqual(len(buf), 1)
        with self.assertRaisesRegex(TypeError, "batch_size: expected an integer"):
            buf.sample(3.9)
        c = copy.copy(buf)
        c.add(o, a, 1.0, o, False)
        self.assertEqual((len(buf), len(c)), (1, 2))

    def test_a_failed_refresh_leaves_the_priorities_as_they_were(self):  # item 14
        buf = dr.ReplayBuffer(20, 1, 1, sampler="deer")
        fill(buf, 20, 1, 1)
        before = buf.probabilities().copy()
        calls = []

        def fails_late(batch):
            calls.append(1)
            if len(calls) == 3:
                raise KeyboardInterrupt
            n = len(batch["index"])
            return np.full(n, 5.0), np.full(n, 1.0)

        with self.assertRaises(KeyboardInterrupt):
            buf.refresh_deer_priorities(fails_late, boundary=10, score=0.5, chunk=4)
        np.testing.assert_array_equal(buf.probabilities(), before)
        ok = lambda b: (np.ones(len(b["index"])), np.ones(len(b["index"])))
        for chunk in (-1, 0):
            with self.assertRaisesRegex(ValueError, "chunk: .* must be at least 1"):
                buf.refresh_deer_priorities(ok, boundary=10, score=0.5, chunk=chunk)
        for bad in (lambda b: (["a"] * len(b["index"]), ok(b)[1]), lambda b: (np.ones((len(b["index"]), 1)), ok(b)[1])):
            with self.assertRaises((TypeError, ValueError)):
                buf.refresh_deer_priorities(bad, boundary=10, score=0.5, chunk=4)
        np.testing.assert_array_equal(buf.probabilities(), before)

    def test_boundary_and_steps_are_checked(self):  # item 15
        buf = dr.ReplayBuffer(20, 1, 1, sampler="deer")
        fill(buf, 10, 1, 1)  # steps 0..9
        b = buf.sample(4)
        with self.assertRaisesRegex(ValueError, "boundary: 1000000 is past every inserted step"):
            buf.update_deer_priorities(b["index"], np.ones(4), np.ones(4), boundary=10**6, score=0.5)
        with self.assertRaisesRegex(TypeError, "boundary: expected an integer"):
            buf.update_deer_priorities(b["index"], np.ones(4), np.ones(4), boundary=3.5, score=0.5)
        with self.assertRaisesRegex(ValueError, "step: 3 is before the newest transition's step 9"):
            buf.add(np.zeros(1), np.zeros(1), 0.0, np.zeros(1), False, step=3)

    def test_settings_errors_name_the_field(self):  # item 18's texts
        with self.assertRaisesRegex(ValueError, "^window = 7 must be a positive multiple of segments"):
            dr.ChangeDetector(window=7, segments=2)
        with self.assertRaisesRegex(ValueError, "per.alpha: nan must be finite"):
            dr.ReplayBuffer(10, 1, 1, sampler="per", per={"alpha": float("nan")})
        buf = dr.ReplayBuffer(10, 1, 1, sampler="per", per={"alpha": np.float32(0.5)})
        self.assertEqual(buf.config["per"]["alpha"], 0.5)
        buf = dr.ReplayBuffer(10, 1, 1, sampler="deer")
        fill(buf, 4, 1, 1)
        with self.assertRaisesRegex(ValueError, "^score: NaN must be finite$"):
            buf.update_deer_priorities([0], [1.0], [1.0], boundary=1, score=float("nan"))

    def test_pickle_and_deepcopy_give_independent_equal_objects(self):
        buf = dr.ReplayBuffer(16, 2, 1, sampler="per", seed=3)
        fill(buf, 10, 2, 1)
        det = dr.ChangeDetector(window=100, segments=10)
        det.push(np.linspace(0, 1, 150))
        for clone in (pickle.loads(pickle.dumps(buf)), copy.deepcopy(buf)):
            np.testing.assert_array_equal(clone.sample(8)["index"], copy.deepcopy(buf).sample(8)["index"])
        d2 = pickle.loads(pickle.dumps(det))
        r = np.linspace(1, 0, 200)
        self.assertEqual(d2.scores(r), copy.deepcopy(det).scores(r))


def _nan_bits():
    """A NaN as the detector's state writes a float (its IEEE bits as an integer)."""
    return int(np.array(np.nan).view(np.uint64))


class Typing(unittest.TestCase):
    def test_the_package_ships_its_types(self):
        """py.typed and the native module's stub travel in the wheel; every public method of the
        package says its argument and return types (what editors and mypy read)."""
        import inspect
        import typing
        here = os.path.dirname(dr.__file__)
        for f in ("py.typed", "_core.pyi"):
            self.assertTrue(os.path.exists(os.path.join(here, f)), f)
        for cls in (dr.ReplayBuffer, dr.ChangeDetector, dr.CriticRing):
            for name, fn in inspect.getmembers(cls, callable):
                if name.startswith("_") and name != "__init__":
                    continue
                hints = typing.get_type_hints(fn)
                self.assertIn("return", hints, f"{cls.__name__}.{name}")
        self.assertEqual(set(typing.get_type_hints(dr.Batch)) >= {"obs", "index", "weight"}, True)


class StubsAndVersion(unittest.TestCase):
    def test_the_stub_names_every_native_name_with_its_parameters(self):
        """_core.pyi against the native module: the same public names in each class and at the
        top, and each native method's parameters (PyO3's text signatures) as the stub writes them."""
        import ast
        from deer_replay import _core
        with open(os.path.join(os.path.dirname(dr.__file__), "_core.pyi"), encoding="utf-8") as f:
            stub = ast.parse(f.read())
        top = {n.name for n in stub.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
        top |= {n.target.id for n in stub.body if isinstance(n, ast.AnnAssign)}
        self.assertEqual(top, {n for n in dir(_core) if not n.startswith("_")} | {"__version__"})
        for cls in (n for n in stub.body if isinstance(n, ast.ClassDef)):
            native = getattr(_core, cls.name)
            methods = {f.name: f for f in cls.body if isinstance(f, ast.FunctionDef)}
            self.assertEqual({m for m in methods if not m.startswith("_")},
                             {m for m in dir(native) if not m.startswith("_")}, cls.name)
            for name, f in methods.items():
                sig = getattr(getattr(native, name), "__text_signature__", None)
                if name == "__init__":
                    sig = native.__text_signature__
                if sig is None:  # a property or a plain attribute: named above
                    continue
                want = [a.arg for a in f.args.args]
                got = [p.strip().split("=")[0] for p in sig.strip("()").split(",") if p.strip() not in ("", "/", "*")]
                got = ["self" if g in ("$self", "$cls", "cls") else g for g in got]
                if name == "__init__":
                    got = ["self"] + got
                self.assertEqual(want, got, f"{cls.name}.{name}")

    def test_one_version_for_the_crate_the_module_and_the_wheel(self):
        from importlib.metadata import PackageNotFoundError, version
        cargo = os.path.join(os.path.dirname(__file__), "..", "Cargo.toml")
        with open(cargo, encoding="utf-8") as f:
            crate = next(line.split('"')[1] for line in f if line.startswith("version"))
        self.assertEqual(dr.__version__, crate)
        try:
            self.assertEqual(version("deer-replay"), crate)
        except PackageNotFoundError:  # imported from a source folder, not an installed wheel
            pass


class ExactArrays(unittest.TestCase):
    def test_arrays_as_the_core_reads_them_and_converted_ones_give_the_same_buffer(self):
        """add's one-call path (contiguous float32, bool done) and its converting path (lists,
        float64, Fortran order, int flags) insert the same transitions: the same draws after."""
        rng = np.random.default_rng(7)
        exact, converted = (dr.ReplayBuffer(100, 3, 2, sampler="per", seed=1) for _ in range(2))
        for step in range(20):
            o, a = rng.standard_normal((4, 3), dtype=np.float32), rng.standard_normal((4, 2), dtype=np.float32)
            r, d = rng.standard_normal(4, dtype=np.float32), rng.random(4) < 0.3
            self.assertEqual(exact.add(o, a, r, o, d, step=step), converted.add(
                np.asfortranarray(o.astype(np.float64)), a.tolist(), r.astype(np.float64), o.tolist(),
                d.astype(np.int64), step=np.int64(step)))
        x, y = exact.sample(16), converted.sample(16)
        for k in ("obs", "action", "reward", "next_obs", "done", "index", "weight"):
            np.testing.assert_array_equal(x[k], y[k], k)
        self.assertEqual(x["obs"].shape, (16, 3))
        self.assertTrue(x["obs"].flags.c_contiguous)

    def test_the_one_call_path_still_refuses_what_add_refuses(self):
        b = dr.ReplayBuffer(100, 3, 2, seed=1)
        o, a, r, d = np.zeros((2, 3), np.float32), np.zeros((2, 2), np.float32), np.zeros(2, np.float32), np.zeros(2, bool)
        b.add(o, a, r, o, d, step=5)
        bad = o.copy()
        bad[1, 2] = np.nan
        with self.assertRaisesRegex(ValueError, "obs: NaN at flat position 5"):
            b.add(bad, a, r, o, d, step=6)
        with self.assertRaisesRegex(ValueError, "step: 4 is before"):
            b.add(o, a, r, o, d, step=4)
        with self.assertRaisesRegex(ValueError, r"action: expected shape \(n, 2\)"):
            b.add(o, np.zeros((2, 3), np.float32), r, o, d)
        with self.assertRaisesRegex(ValueError, "done: 3 rows for 2"):
            b.add(o, a, r, o, np.zeros(3, bool))
        self.assertEqual(len(b), 2)


class Readme(unittest.TestCase):
    def test_the_readme_snippet_runs_as_written(self):
        readme = os.path.join(os.path.dirname(__file__), "..", "..", "..", "README.md")
        with open(readme, encoding="utf-8") as f:
            text = f.read()
        block = text.split("DEER's replay in a Python trainer", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
        scope = {}
        exec(compile(block, "README.md", "exec"), scope)  # a NameError or a refusal fails the test
        self.assertEqual(len(scope["buf"]), 1000)


@unittest.skipUnless(os.environ.get("DEER_BIN"), "DEER_BIN (the deer binary) not set")
class Detector(unittest.TestCase):
    """The same stream through ChangeDetector and through `deer detect`: the same scores."""

    def test_the_detector_matches_deer_detect(self):
        rng = np.random.default_rng(4)
        r = np.concatenate([rng.normal(1.0, 0.3, 600), rng.normal(0.2, 0.3, 600)])
        settings = {"window": 100, "segments": 10, "score_every": 20, "arm": "always"}
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "rewards.txt")
            np.savetxt(path, r, fmt="%.17g")
            trace = os.path.join(d, "trace.csv")
            out = subprocess.run(
                [os.environ["DEER_BIN"], "detect", "--rewards", path, "--window", "100",
                 "--segments", "10", "--score-every", "20", "--arm", "always", "--seed", "7", "--out", trace],
                check=True, capture_output=True, text=True,
            )
            rust = json.loads(out.stdout)
            ref = np.loadtxt(trace, delimiter=",", skiprows=1)
        det = dr.ChangeDetector(seed=7, **settings)
        # fed in uneven pieces: the stream, not the calls, decides the scores
        scores = det.scores(r[:333]) + det.scores(r[333:])
        np.testing.assert_array_equal([t for t, _, _ in scores], ref[:, 0])
        np.testing.assert_array_equal([s for _, s, _ in scores], ref[:, 1])
        self.assertEqual([c for _, _, c in scores if c is not None], rust["change_points"])
        self.assertTrue(any(500 <= c <= 700 for c in rust["change_points"]), rust["change_points"])

    def test_a_restored_detector_continues_the_stream(self):
        rng = np.random.default_rng(5)
        r = rng.normal(0.0, 1.0, 700)
        a = dr.ChangeDetector(seed=1, window=100, segments=10, score_every=50)
        a.push(r[:350])
        b = dr.ChangeDetector(seed=99, window=100, segments=10, score_every=50)
        b.load_state_dict(a.state_dict())
        self.assertEqual(a.scores(r[350:]), b.scores(r[350:]))


if __name__ == "__main__":
    unittest.main()
