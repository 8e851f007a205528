"""sslbench.config.validate: one-line errors with the nearest valid key, also inside lists of models."""

from __future__ import annotations

import pytest
from pydantic import Field

from sslbench.config import StrictModel, validate
from sslbench.errors import UserError


class Leaf(StrictModel):
    variant: str = "on"
    seed: int = 0


class Item(StrictModel):
    name: str = "a"
    axes: Leaf = Field(default_factory=Leaf)


class Root(StrictModel):
    items: list[Item] = Field(default_factory=list)
    maybe: list[Item] | None = None
    pair: tuple[Leaf, ...] = ()
    leaf: Leaf | None = None


@pytest.mark.parametrize("data, message", [
    ({"leaf": {"varaint": "x"}}, "where: unknown key 'leaf.varaint'; did you mean 'leaf.variant'?"),
    ({"items": [{}, {"axes": {"varaint": "x"}}]},
     "where: unknown key 'items.1.axes.varaint'; did you mean 'items.1.axes.variant'?"),
    ({"items": [{"nmae": "b"}]}, "where: unknown key 'items.0.nmae'; did you mean 'items.0.name'?"),
    ({"maybe": [{"axes": {"sed": 1}}]}, "where: unknown key 'maybe.0.axes.sed'; did you mean 'maybe.0.axes.seed'?"),
    ({"pair": [{"sede": 1}]}, "where: unknown key 'pair.0.sede'; did you mean 'pair.0.seed'?"),
    ({"items": [{"axes": {"zzz": 1}}]}, "where: unknown key 'items.0.axes.zzz'; valid keys: variant, seed"),
    ({"itmes": []}, "where: unknown key 'itmes'; did you mean 'items'?"),
])
def test_unknown_key_hint(data, message):
    with pytest.raises(UserError) as exc:
        validate(Root, data, where="where")
    assert str(exc.value) == message


def test_grid_block_axes_hint():
    from sslbench.runner.recipe import Grid

    with pytest.raises(UserError, match=r"unknown key 'blocks\.0\.axes\.varaint'; did you mean 'blocks\.0\.axes\.variant'\?"):
        validate(Grid, {"blocks": [{"name": "on", "axes": {"varaint": ["on"]}}]}, where="recipe r grid")
