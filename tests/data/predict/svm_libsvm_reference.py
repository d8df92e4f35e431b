#!/usr/bin/env python3
"""LibSVM reference outputs for src/predict/svm.rs (the Mallampati classifier's SVM, thesis ch. 3).

scikit-learn's SVC wraps LibSVM 3.x. For two data sets this script records what LibSVM computes,
so that the Rust SVM (SMO with second-order working-set selection, Platt's sigmoid by the
Newton method of Lin, Lin and Weng 2007) is held to it:

* "gaussians": two overlapping unit Gaussians in 2-D (class 1 around (+0.5, +0.5), class 0
  around (-0.5, -0.5)), 60 each, RBF kernel gamma = 0.5, C = 1;
* "ring": the inner disc and outer ring of the unit test
  `rbf_svm_separates_a_ring_and_probabilities_follow_the_decision` (same formula), gamma = 1,
  C = 10.

For each it writes the training set, the test points, LibSVM's decision values on the test
points (tolerance 1e-3, as ours), Platt's sigmoid fitted by scikit-learn's own implementation
(`sklearn.calibration._sigmoid_calibration`, a different optimiser of the same objective) on
LibSVM's decision values of the training set, and P(class 1) on the test points from
SVC(probability=True) for ten random_state values: LibSVM fits the sigmoid on a random 5-fold
cross-validation, so those ten give LibSVM's own seed-to-seed spread, the tolerance for ours.

    python3 -m venv /tmp/venv && /tmp/venv/bin/pip install scikit-learn numpy
    /tmp/venv/bin/python tests/data/predict/svm_libsvm_reference.py > tests/data/predict/svm_libsvm_reference.json
"""

import json
import math

import numpy as np
import sklearn
from sklearn.calibration import _sigmoid_calibration
from sklearn.svm import SVC


def gaussians():
    rng = np.random.RandomState(7)
    positive = rng.normal(0.0, 1.0, size=(60, 2)) + 0.5
    negative = rng.normal(0.0, 1.0, size=(60, 2)) - 0.5
    x = np.vstack([positive, negative])
    y = np.array([1] * 60 + [0] * 60)
    line = [[t, t] for t in np.linspace(-2.0, 2.0, 17)]
    off_axis = [[1.5, -1.0], [-1.0, 1.5], [0.0, 0.0], [2.5, 0.5], [-0.3, -2.2]]
    return x, y, np.array(line + off_axis), 0.5, 1.0


def ring():
    x, y = [], []
    for k in range(40):
        angle = k * 0.157
        r_in = 0.3 + 0.7 * ((k * 7) % 10) / 10.0
        r_out = 2.0 + ((k * 3) % 10) / 10.0
        x.append([r_in * math.cos(angle), r_in * math.sin(angle)])
        y.append(1)
        x.append([r_out * math.cos(angle), r_out * math.sin(angle)])
        y.append(0)
    test = [[0.0, 0.1], [0.0, -2.6], [1.2, 0.0], [1.5, 0.0], [1.8, 0.0], [0.0, 1.5]]
    return np.array(x), np.array(y), np.array(test), 1.0, 10.0


def reference(name, x, y, test, gamma, c):
    svc = SVC(kernel="rbf", gamma=gamma, C=c, tol=1e-3)
    svc.fit(x, y)
    assert list(svc.classes_) == [0, 1]
    train_decision = svc.decision_function(x)
    a, b = _sigmoid_calibration(train_decision, y)
    probabilities = []
    for seed in range(10):
        model = SVC(kernel="rbf", gamma=gamma, C=c, tol=1e-3, probability=True, random_state=seed)
        model.fit(x, y)
        probabilities.append(model.predict_proba(test)[:, 1].tolist())
    return {
        "name": name,
        "gamma": gamma,
        "c": c,
        "train_x": x.tolist(),
        "train_positive": [bool(v) for v in y],
        "test_x": test.tolist(),
        "test_decision": svc.decision_function(test).tolist(),
        "support_vectors": int(svc.n_support_.sum()),
        "train_decision": train_decision.tolist(),
        "platt_on_train_decision": [float(a), float(b)],
        "test_probability_by_seed": probabilities,
    }


def main():
    sets = [reference("gaussians", *gaussians()), reference("ring", *ring())]
    print(json.dumps({"generator": "tests/data/predict/svm_libsvm_reference.py",
                      "sklearn": sklearn.__version__, "sets": sets}, indent=1))


if __name__ == "__main__":
    main()
