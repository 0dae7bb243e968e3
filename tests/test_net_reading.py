"""What a network run reads of its network, read faster without reading anything else: one
junction looked at alone, candidates without starting SUMO for their longitude and latitude, and a
network file renamed into place keeping its parse (docs/networks.md "Wall time")."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import sumo as sumo_pkg

from cavsumo.errors import NetworkError
from cavsumo.network import osm
from cavsumo.network.reader import _candidates, _pick_junction
from cavsumo.network.sumonet import read_net, renamed

TOOLS = Path(sumo_pkg.__file__).parent / "tools"
NETS = [
    TOOLS / "game" / "grid6" / "grid6.net.xml",
    TOOLS / "game" / "square" / "square.net.xml",
    TOOLS / "game" / "bs3d" / "bs.net.xml",
    TOOLS / "game" / "kuehne" / "kuehne.net.xml",
    TOOLS / "game" / "corridor" / "corridor.net.xml",
]


@pytest.mark.parametrize("path", NETS, ids=lambda p: p.parent.name)
def test_each_junction_is_picked_alone_as_the_whole_scan_picks_it(path):
    net = read_net(path, internal=True)
    found = {node.getID() for _n, node in _candidates(net)}
    assert found  # (every one of these nets has candidates)
    for node in net.getNodes():
        if node.getID() in found:
            assert _pick_junction(net, node.getID(), path) is node
        else:
            with pytest.raises(NetworkError, match="usable junctions: "):
                _pick_junction(net, node.getID(), path)
    with pytest.raises(NetworkError, match="is missing"):
        _pick_junction(net, "no such junction", path)


def test_candidates_without_their_longitude_and_latitude_are_the_same_junctions():
    drt = TOOLS / "game" / "DRT" / "osm.net.xml"  # geo-referenced (an OSM import)
    with_geo, without = osm.candidates(drt), osm.candidates(drt, lonlat=False)
    assert with_geo and all(c.lon is not None and c.lat is not None for c in with_geo)
    assert all(c.lon is None and c.lat is None for c in without)
    strip = [(c.junction_id, c.x, c.y, c.arms, c.lanes_per_arm, c.node_type) for c in with_geo]
    assert strip == [(c.junction_id, c.x, c.y, c.arms, c.lanes_per_arm, c.node_type) for c in without]


def test_a_network_file_renamed_into_place_keeps_its_parse_and_a_new_one_is_read(tmp_path):
    first, final = tmp_path / "work.net.xml", tmp_path / "net.xml"
    shutil.copy(NETS[0], first)
    parsed = read_net(first, internal=True), read_net(first, internal=False)
    os.replace(first, final)
    renamed(first, final)
    assert (read_net(final, internal=True), read_net(final, internal=False)) == parsed
    # another file under the old name is another network
    shutil.copy(NETS[1], first)
    again = read_net(first, internal=True)
    assert again is not parsed[0]
    assert {n.getID() for n in again.getNodes()} != {n.getID() for n in parsed[0].getNodes()}
