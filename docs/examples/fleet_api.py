"""Run a fleet from Python and read its result (docs/ROS.md, "The Python API").

    python docs/examples/fleet_api.py [--weights W.pt] [--domain-id D] [--output out.json]

Starts a 16-agent fleet (simulator, policy nodes), runs one episode, hot-reloads nothing,
prints the metrics and leaves no process behind, also on Ctrl-C or an error.
"""
import argparse

from mapf_gpt_ros import Fleet, FleetConfig


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--weights", default=None, help="checkpoint (default: the shipped one)")
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--output", default=None, help="also write the episode record here")
    args = parser.parse_args()

    config = FleetConfig(map="random:20x20:0.2", agents=16, seed=0, max_steps=64,
                         weights=args.weights, greedy=True, domain_id=args.domain_id,
                         output=args.output)
    with Fleet(config) as fleet:   # starts every process; leaving the block stops them all
        result = fleet.run()       # one episode, to its end
    print(f"status {result.status}, ISR {result.metrics['ISR']:.2f}, SoC {result.metrics['SoC']}, "
          f"{result.trajectories.shape[0] - 1} steps, missed {result.missed_actions}, "
          f"rejected {result.rejected_messages}, start-up {result.startup_seconds:.1f} s")
    # agent 3's cell at every step: result.trajectories[:, 3]  (row, col)
    return 0 if result.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
