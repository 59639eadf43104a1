"""A sweep's runs.csv ends in run-id order, whatever order the runs finished in."""

import csv

from pneuseal_mj.sweep import execute as sweep


def test_runs_csv_is_sorted_by_numeric_run_id(tmp_path):
    # ids 0..11 written as they finished (out of order, as parallel workers deliver them): the
    # file must end sorted by the id as a number, 2 before 10 (as text "10" < "2")
    path = tmp_path / "runs.csv"
    order = [3, 10, 0, 2, 11, 1, 9, 4, 8, 5, 7, 6]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "status"])
        w.writerows([[str(i), f"s{i}"] for i in order])
    assert sweep._sort_rows(path) == 12
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["run", "status"]
    assert [r[0] for r in rows[1:]] == [str(i) for i in range(12)]
    assert all(r[1] == f"s{r[0]}" for r in rows[1:])  # each row keeps its own values
