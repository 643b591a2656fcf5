"""Run the thesis's square case from Python, print its MSE, save the results folder."""

import cnpc

scenario = cnpc.load_scenario("examples/square.toml", overrides=["controller.horizon=3"])
result = cnpc.run(scenario)
print({axis: f"{value:.2e}" for axis, value in result.metrics["mse"].items()})
result.save("results/square-api")
