"""Writes VITA's rewards (or per-frame progress) into a copy of a LeRobot dataset, with the
statistics LeRobot keeps for every feature (`meta/stats.json` and the per-episode ones).

    vita encode --lerobot DATASET --camera top --encoder E --out stores/ds
    vita relabel --format lerobot --checkpoint runs/vita --store stores/ds --reward delta --out rewards.parquet
    python examples/python/lerobot_progress.py --dataset DATASET --rewards rewards.parquet --out DATASET_vita

`--column progress --source value` writes the values of `vita score --format lerobot` as a
`progress` feature instead. The copy loads with lerobot's `LeRobotDataset(repo_id, root=out)`.
"""

import argparse
import json

import vita.lerobot


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="the LeRobot dataset's folder")
    parser.add_argument("--rewards", required=True, help="the Parquet table vita wrote")
    parser.add_argument("--out", required=True, help="the copy to write (a new folder)")
    parser.add_argument("--column", default="next.reward")
    parser.add_argument("--source", default="reward", help="the table's column: reward, value or delta")
    args = parser.parse_args()
    out = vita.lerobot.write_rewards(args.dataset, args.rewards, args.out, column=args.column,
                                     source=args.source)
    stats = json.loads((out / "meta" / "stats.json").read_text())[args.column]
    print(json.dumps({"out": str(out), "column": args.column, "stats": stats}))


if __name__ == "__main__":
    main()
