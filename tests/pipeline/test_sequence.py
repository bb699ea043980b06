"""priorlib make-sequence: a Replica-format scene rendered into vMAP's sequence layout."""

import numpy as np

from online.camera import backproject_depth
from online.sequences import VmapReplicaSequence


def test_sequence_of_a_scene(replica_scene, tmp_path, cli):
    """Frames read back through online.sequences: the objects' instance ids, background classes
    turned to 0, and depth that lands on the object's own triangles."""
    import trimesh

    from pipeline.sources.ingest import load_replica_mesh

    src, truth = replica_scene
    out = tmp_path / "seq"
    res = cli("make-sequence", src, "-o", out, "--frames", "4", "--width", "160", check=True)
    assert '"frames": 4' in res.stdout
    seq = VmapReplicaSequence(out)  # camera.json gives its K
    assert len(seq) == 4 and seq[0].color.shape == (91, 160, 3)
    m = load_replica_mesh(src)
    seen = set()
    for f in seq:
        ids = set(np.unique(f.instances).tolist()) - {0}
        assert not ids & set(truth["background"])  # floor and wall pixels read as 0
        seen |= ids
        for iid in ids & set(truth["objects"]):
            pts = backproject_depth(np.where(f.instances == iid, f.depth, 0.0), f.K, f.T_world_cam)
            mesh = trimesh.Trimesh(
                m["vertices"], m["triangles"][m["object_id"] == iid], process=False
            )
            _, dist, _ = trimesh.proximity.closest_point(mesh, pts[:: max(1, len(pts) // 200)])
            assert np.median(dist) < 1e-3 and np.quantile(dist, 0.9) < 3e-3, iid  # mm depth
    assert set(truth["objects"]) <= seen


def test_bad_scene_exits_2(tmp_path, cli):
    res = cli("make-sequence", tmp_path, "-o", tmp_path / "seq")
    assert res.returncode == 2 and "info_semantic.json" in res.stderr
    assert not (tmp_path / "seq").exists()
