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


class Later(StrictModel):
    """A config with a field added later: its dump leaves it out at the old behaviour's value."""

    dump_omits = {"extra": None, "mode": "old"}
    seed: int = 0
    extra: int | None = None
    mode: str = "old"
    leaf: Leaf = Field(default_factory=Leaf)


def test_dump_omits_leaves_fields_out_only_at_their_given_value_nested_too():
    assert Later().model_dump() == {"seed": 0, "leaf": {"variant": "on", "seed": 0}}
    assert Later().model_dump_json() == '{"seed":0,"leaf":{"variant":"on","seed":0}}'
    assert Later(extra=0, mode="new").model_dump() == {"seed": 0, "extra": 0, "mode": "new",
                                                       "leaf": {"variant": "on", "seed": 0}}

    class Outer(StrictModel):
        inner: Later = Field(default_factory=Later)

    assert Outer(inner={"mode": "new"}).model_dump() == {"inner": {"seed": 0, "mode": "new",
                                                                   "leaf": {"variant": "on", "seed": 0}}}
    assert Leaf.dump_omits == {} and StrictModel.dump_omits == {}  # no class shares another's mapping
    assert Later.model_validate(Later(extra=3).model_dump()) == Later(extra=3)
