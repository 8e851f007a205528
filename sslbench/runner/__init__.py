"""The ablation runner: recipes, grid expansion, the runs store and the engines that execute runs.

Light on imports (no torch), so worker processes can unpickle tasks before setting thread budgets.
"""
