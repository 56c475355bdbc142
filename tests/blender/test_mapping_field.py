# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's Mapping field (Scene.microcap.mapping): a search-enabled text field listing
"auto" and every mapping preset (rigs/mappings/*.json and user presets) to pick from, filtered
by what is typed; any text (a preset name, a mapping file) is still accepted, and the operators
and the Python API keep taking preset names as strings."""
import addon_utils
import bpy
import pytest

from microcap_blender import mapping, properties

MODULE = "microcap_blender"


@pytest.fixture
def enabled():
    addon_utils.enable(MODULE, default_set=True)
    yield bpy.context.scene.microcap
    addon_utils.disable(MODULE, default_set=True)


def test_the_field_lists_auto_and_every_preset():
    items = properties.mapping_suggestions(None, bpy.context, "")
    names = [name for name, _ in items]
    assert names[0] == "auto"
    assert set(mapping.list_presets()) <= set(names)
    assert {"hanim", "mixamo", "cmu_bvh", "rigify_deform", "blender_metarig", "mpfb_default"} <= set(names)
    labels = dict(items)
    assert labels["mixamo"] == mapping.load_preset("mixamo").name
    # Typing filters by preset name or display name.
    assert [n for n, _ in properties.mapping_suggestions(None, bpy.context, "mixa")] == ["mixamo"]
    assert "cmu_bvh" in [n for n, _ in properties.mapping_suggestions(None, bpy.context, "CMU")]
    assert properties.mapping_suggestions(None, bpy.context, "no such rig") == []


def test_the_property_is_search_enabled_text(enabled):
    st = enabled
    prop = type(st).bl_rna.properties["mapping"]
    assert prop.type == "STRING" and st.mapping == "auto"
    for value in ("hanim", "/some/where/my_rig.json", "auto"):
        st.mapping = value  # suggestions, not a closed list
        assert st.mapping == value
