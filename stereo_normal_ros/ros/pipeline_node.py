# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The single-process pipeline: the matcher and the triangulation node in one process.

Executable ``stereo_pipeline_node`` (what ``single_process:=true`` of
``launch/stereo_pipeline.launch.py`` starts): the two nodes as their own
modules build them, :class:`~stereo_normal_ros.ros.matcher_node.MatcherNode`
and :class:`~stereo_normal_ros.ros.triangulation_node.TriangulationNode`,
spun by one single-threaded executor. The matcher hands every
``keypoint_pairs`` cloud in memory to the triangulation node's pair path
(:meth:`~stereo_normal_ros.ros.frame_matching.FrameMatcher.add_pairs_consumer`
to :meth:`~stereo_normal_ros.ros.pair_path.PairPath.on_keypoints`), neither
serialized nor deserialized; the triangulation node does not subscribe
``keypoint_pairs``, which the matcher still publishes for recording and
inspection. The points are those of the two-process pipeline, bit for bit.
Everything else (camera info, ``keypoint_tracks``, services, parameters,
``/diagnostics``) is each node's own, as in two processes.

One executor thread runs both nodes' callbacks; the matcher matches in a
thread of its own and posts each pair cloud to that executor thread, so the
pair path is never entered from two threads at once. Both nodes read their sections of the
same parameter file; a ``__node`` remapping would rename both, so the
launch file gives this process no node name.
"""

import sys
from typing import Sequence

from stereo_normal_ros.ros.matcher_node import MatcherNode
from stereo_normal_ros.ros.runtime import run_node
from stereo_normal_ros.ros.triangulation_node import TriangulationNode

__all__ = ['PIPELINE_NAME', 'connect', 'main', 'make_pipeline']

#: The name of the process in its error lines.
PIPELINE_NAME = 'stereo_pipeline'


def connect(matcher: MatcherNode, triangulation: TriangulationNode) -> None:
    """Hand the matcher's ``keypoint_pairs`` clouds to the triangulation node's pair path."""
    def answer(cloud: object) -> None:
        # As its keypoint_pairs subscription would: only while it is active.
        if triangulation.active:
            triangulation.reporter.guarded(triangulation.pairs.on_keypoints, cloud)

    def on_pairs(cloud: object) -> None:
        # The matcher matches in a thread of its own: the pair path runs in
        # the executor's thread, as every other callback of the node.
        triangulation.post(lambda: answer(cloud))
    matcher.add_pairs_consumer(on_pairs)


def make_pipeline(*, warm_up_kernel: bool = True,
                  **kwargs: object) -> tuple[MatcherNode, TriangulationNode]:
    """
    Build both nodes, connected: (matcher, triangulation node).

    Parameters
    ----------
    warm_up_kernel : bool
        Whether the triangulation node compiles its kernels now (else call
        its ``warm_up_kernel()`` before the first pair).
    **kwargs
        For both nodes' ``rclpy.node.Node`` (``context``, ``parameter_overrides``).

    """
    triangulation = TriangulationNode(warm_up_kernel=warm_up_kernel, pairs_in_process=True,
                                      **kwargs)
    try:
        matcher = MatcherNode(**kwargs)
    except BaseException:
        triangulation.destroy_node()
        raise
    connect(matcher, triangulation)
    matcher.reporter.info('single process: keypoint_pairs pass to the triangulation node '
                          'in memory (and are published)')
    return matcher, triangulation


def main(args: Sequence[str] | None = None) -> int:
    """Run both nodes until shutdown (``ros2 run stereo_normal_ros stereo_pipeline_node``)."""
    def make_nodes() -> tuple[MatcherNode, TriangulationNode]:
        return make_pipeline(warm_up_kernel=False)
    # As the triangulation node's own main(): the kernel is warmed up once
    # both nodes exist, so that a signal meanwhile is a clean shutdown.
    return run_node(make_nodes, PIPELINE_NAME, args=args,
                    prepare=_warm_up)


def _warm_up(nodes: tuple[MatcherNode, TriangulationNode]) -> None:
    """Start both nodes' kernel warm-ups in the background (numpy serves meanwhile)."""
    matcher, triangulation = nodes
    triangulation.warm_up_kernel()
    matcher.start_kernel_warm_up()


if __name__ == '__main__':
    sys.exit(main())
