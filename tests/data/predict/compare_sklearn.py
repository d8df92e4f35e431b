#!/usr/bin/env python3
"""Repeat airway-booth's final classification stage with scikit-learn on identical partitions.

The thesis (4.3.3) used scikit-learn's RandomForestClassifier; airway-booth has its own forest
(src/predict/forest.rs). This script checks that the two agree and compares their speed:

    airway-booth demo-cohort --out cohort.csv
    airway-booth evaluate --cohort cohort.csv --label label --export-partitions partitions.json
    python3 tests/data/predict/compare_sklearn.py --cohort cohort.csv --partitions partitions.json

For every scenario and partition of partitions.json it trains
RandomForestClassifier(criterion="entropy", bootstrap=True, n_estimators and max_features as
ours, all other settings at their defaults, which ours mirror) on the same training patients and
the same selected features, scores the same test patients, and prints the mean test AUC of both
implementations, their difference (goal: within +-0.01), both wall times of that stage (fit +
test scoring, summed over partitions) and their ratio (goal: ours <= 0.5 x scikit-learn's).
"""

import argparse
import csv
import json
import sys
import time

import numpy as np
from sklearn.ensemble import RandomForestClassifier
from sklearn.metrics import roc_auc_score


def read_cohort(path, id_column, label_column):
    with open(path, newline="", encoding="utf-8") as handle:
        rows = [line for line in handle if not line.lstrip().startswith("#")]
    reader = csv.reader(rows)
    header = [h.strip() for h in next(reader)]
    id_index = header.index(id_column)
    label_index = header.index(label_column)
    feature_indices = [i for i in range(len(header)) if i not in (id_index, label_index)]
    ids, labels, values = [], [], []
    for record in reader:
        ids.append(record[id_index].strip())
        labels.append(record[label_index].strip().lower())
        values.append([float(record[i]) for i in feature_indices])
    names = [header[i] for i in feature_indices]
    return ids, np.array(labels), np.array(values, dtype=np.float64), names


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cohort", required=True)
    parser.add_argument("--partitions", required=True)
    parser.add_argument("--id", default="id")
    parser.add_argument("--label", default="label")
    parser.add_argument("--n-jobs", type=int, default=None,
                        help="scikit-learn threads (default: the thread count recorded in partitions.json)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    ids, labels, x, names = read_cohort(args.cohort, args.id, args.label)
    row_of = {patient: row for row, patient in enumerate(ids)}
    column_of = {name: column for column, name in enumerate(names)}
    with open(args.partitions, encoding="utf-8") as handle:
        export = json.load(handle)
    if export.get("format") != "airway-booth-partitions/1":
        sys.exit(f"{args.partitions}: not an airway-booth partitions file (format {export.get('format')!r})")
    n_jobs = args.n_jobs if args.n_jobs is not None else export["n_threads"]
    if export.get("banner"):
        print(f"*** {export['banner']} ***")
    print(f"cohort {args.cohort}: {len(ids)} patients, {len(names)} features; "
          f"{export['n_trees']} trees; scikit-learn n_jobs={n_jobs}")
    print(f"{'scenario':<20} {'R':>4} {'AUC ours':>9} {'AUC sklearn':>12} {'diff':>8} "
          f"{'s ours':>8} {'s sklearn':>10} {'ratio':>6}")
    totals = [0.0, 0.0]
    for scenario in export["scenarios"]:
        ours_auc, sklearn_auc, ours_seconds, sklearn_seconds = [], [], 0.0, 0.0
        for partition in scenario["partitions"]:
            train = [row_of[p] for p in partition["train_ids"]]
            test = [row_of[p] for p in partition["test_ids"]]
            columns = [column_of[f] for f in partition["selected_features"]]
            x_train = np.ascontiguousarray(x[np.ix_(train, columns)])
            x_test = np.ascontiguousarray(x[np.ix_(test, columns)])
            y_train = labels[train] == "difficult"
            y_test = labels[test] == "difficult"
            started = time.perf_counter()
            forest = RandomForestClassifier(
                n_estimators=export["n_trees"],
                criterion="entropy",
                max_features=partition["max_features"],
                bootstrap=True,
                n_jobs=n_jobs,
                random_state=args.seed + partition["index"],
            )
            forest.fit(x_train, y_train)
            scores = forest.predict_proba(x_test)[:, 1]
            sklearn_seconds += time.perf_counter() - started
            sklearn_auc.append(roc_auc_score(y_test, scores))
            ours_auc.append(partition["test_auc"])
            ours_seconds += partition["final_stage_seconds"]
        totals[0] += ours_seconds
        totals[1] += sklearn_seconds
        ours_mean, sklearn_mean = float(np.mean(ours_auc)), float(np.mean(sklearn_auc))
        print(f"{scenario['scenario']:<20} {len(ours_auc):>4} {ours_mean:>9.4f} {sklearn_mean:>12.4f} "
              f"{ours_mean - sklearn_mean:>+8.4f} {ours_seconds:>8.2f} {sklearn_seconds:>10.2f} "
              f"{ours_seconds / sklearn_seconds:>6.3f}")
    print(f"wall-time ratio ours / scikit-learn over all scenarios: {totals[0] / totals[1]:.3f}")


if __name__ == "__main__":
    main()
