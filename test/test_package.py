# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The package builds with colcon and installs where ros2 run / ros2 launch look."""

import ast
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

from catkin_pkg.package import parse_package
import pytest
from waiting import HANG_GUARD_S, NODE_ACTIVE_LINE, OutputLines, wait_until
import yaml

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
LAUNCH_FILE = PACKAGE_ROOT / 'launch' / 'stereo_normal.launch.py'
PIPELINE_LAUNCH_FILE = PACKAGE_ROOT / 'launch' / 'stereo_pipeline.launch.py'


def _package_files():
    """Return the package's files as git sees them (tracked and new, not ignored)."""
    result = subprocess.run(
        ['git', 'ls-files', '--cached', '--others', '--exclude-standard'],
        cwd=PACKAGE_ROOT, capture_output=True, text=True, check=True)
    return [line for line in result.stdout.splitlines()
            if (PACKAGE_ROOT / line).is_file()]


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Build the package with colcon in a scratch workspace; return its install dir."""
    workspace = tmp_path_factory.mktemp('ws')
    source = workspace / 'src' / 'stereo_normal_ros'
    for relative in _package_files():
        target = source / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(PACKAGE_ROOT / relative, target)
    colcon = pathlib.Path(sys.executable).parent / 'colcon'
    result = subprocess.run(
        [str(colcon), 'build', '--event-handlers', 'console_direct-'],
        cwd=workspace, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / 'install'


def test_package_xml_is_valid_format_3():
    package = parse_package(str(PACKAGE_ROOT / 'package.xml'))
    package.validate()
    assert package.name == 'stereo_normal_ros'
    assert package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    exec_depends = {d.name for d in package.exec_depends}
    assert {'rclpy', 'sensor_msgs', 'std_msgs', 'std_srvs', 'python3-numpy',
            'python3-opencv'} <= exec_depends
    assert {'ament_flake8', 'ament_pep257'} <= {d.name for d in package.test_depends}
    assert all('@' in m.email for m in package.maintainers)


# Import names whose rosdep key is not the name itself (every other third-party
# import is a ROS package of that name: rclpy, sensor_msgs, launch_ros ...).
ROSDEP_KEYS = {
    'cv2': 'python3-opencv',
    'numpy': 'python3-numpy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'rosbags': 'python3-rosbags-pip',
    'skimage': 'python3-skimage',
    'catkin_pkg': 'python3-catkin-pkg-modules',
    'pytest': 'python3-pytest',
    'numba': 'python3-numba',
}


def _third_party_imports(paths):
    """Return {top-level import name: [files]} of the imports outside stdlib and the package."""
    found = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in sys.stdlib_module_names and top != 'stereo_normal_ros':
                    found.setdefault(top, []).append(str(path.relative_to(PACKAGE_ROOT)))
    return found


# Imported only by the real-data tools (demo --real, bench-matcher), which say in
# one line what to install when it is missing: a test dependency, not a run one.
REAL_DATA_ONLY = {'skimage'}


def test_package_xml_declares_every_third_party_import():
    package = parse_package(str(PACKAGE_ROOT / 'package.xml'))
    exec_depends = {d.name for d in package.exec_depends}
    test_depends = {d.name for d in package.test_depends}
    assert all(ROSDEP_KEYS.get(name, name) in test_depends for name in REAL_DATA_ONLY)
    modules = sorted((PACKAGE_ROOT / 'stereo_normal_ros').rglob('*.py')) + [LAUNCH_FILE]
    imports = _third_party_imports(modules)
    assert {'rclpy', 'numpy', 'rosbags', 'matplotlib', 'ament_index_python',
            'rcl_interfaces'} <= set(imports)
    missing = {name: sorted(set(files)) for name, files in imports.items()
               if ROSDEP_KEYS.get(name, name) not in exec_depends and name not in REAL_DATA_ONLY}
    assert missing == {}, 'package.xml lacks <exec_depend> for these imports: ' + ', '.join(
        f'{name} (key {ROSDEP_KEYS.get(name, name)}, in {files[0]})'
        for name, files in missing.items())
    # The tests may use the test dependencies too (the scripts here use the venv's tools).
    tests = sorted(p for p in (PACKAGE_ROOT / 'test').rglob('*.py'))
    local = {p.stem for p in tests}
    keys = exec_depends | {d.name for d in package.test_depends}
    missing = sorted(name for name in _third_party_imports(tests)
                     if name not in local and ROSDEP_KEYS.get(name, name) not in keys)
    assert missing == []


def test_the_real_data_demo_without_scikit_image_is_one_error_line(tmp_path):
    code = ('import sys; sys.modules["skimage"] = None; from stereo_normal_ros.tools.cli '
            'import main; sys.exit(main(["demo", "--real", "--output", %r]))' % str(tmp_path))
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=HANG_GUARD_S)
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr
    assert 'error: the Middlebury Motorcycle pair needs scikit-image' in result.stderr


def test_a_missing_optional_package_is_one_error_line(tmp_path, monkeypatch):
    # Each package hidden as an import that fails (sys.modules[name] = None).
    for module in ('rosbags', 'matplotlib'):
        code = ('import sys; sys.modules[%r] = None; from stereo_normal_ros.tools.cli import '
                'main; sys.exit(main(["demo", "--output", %r]))' % (module, str(tmp_path)))
        result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                                timeout=HANG_GUARD_S)
        assert result.returncode == 2, result.stderr
        assert result.stderr.startswith(f'error: the demo needs the Python package {module} '
                                        '(rosdep key python3-')
        assert result.stderr.count('\n') == 1 and 'Traceback' not in result.stderr
        assert result.stdout == '' and not (tmp_path / 'node.log').exists()
    script = PACKAGE_ROOT / 'test' / 'data' / 'make_replay_bag.py'
    code = ('import runpy, sys; sys.modules["rosbags"] = None; '
            f'sys.argv = ["x", "--output", {str(tmp_path / "bag")!r}]; '
            f'runpy.run_path({str(script)!r}, run_name="__main__")')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=HANG_GUARD_S)
    assert result.returncode == 2 and result.stderr == (
        'error: make_replay_bag.py needs the Python package rosbags (rosdep key '
        'python3-rosbags-pip), which cannot be imported: pip install rosbags (no apt '
        'package)\n')
    from stereo_normal_ros.tools.dependencies import MissingDependencyError, require
    monkeypatch.setitem(sys.modules, 'skimage', None)
    with pytest.raises(MissingDependencyError, match=r'^the real-data demo needs the Python '
                       r'package scikit-image \(rosdep key python3-skimage\)'):
        require('skimage', what='the real-data demo')


def test_colcon_installs_what_ros2_run_and_launch_need(colcon_install):
    prefix = colcon_install / 'stereo_normal_ros'
    share = prefix / 'share' / 'stereo_normal_ros'
    # The ament index marker that `ros2 pkg` / `ros2 run` use to find the package.
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / \
        'stereo_normal_ros'
    assert marker.is_file()
    # `ros2 run stereo_normal_ros triangulation_node` runs <prefix>/lib/<package>/<exe>.
    for name in ('triangulation_node', 'stereo_matcher_node', 'stereo_pipeline_node'):
        executable = prefix / 'lib' / 'stereo_normal_ros' / name
        assert executable.is_file() and os.access(executable, os.X_OK), name
        assert f"'console_scripts', '{name}'" in executable.read_text()
    assert (share / 'launch' / 'stereo_pipeline.launch.py').read_bytes() == \
        PIPELINE_LAUNCH_FILE.read_bytes()
    # `ros2 launch stereo_normal_ros stereo_normal.launch.py` looks in share/<pkg>/launch.
    assert (share / 'launch' / 'stereo_normal.launch.py').read_bytes() == \
        LAUNCH_FILE.read_bytes()
    assert (share / 'config' / 'stereo_normal.yaml').is_file()
    assert (share / 'config' / 'fastdds_large_images.xml').is_file()
    assert (share / 'package.xml').is_file()
    # The ament index, asked as ros2 asks it, finds the package there.
    code = ('from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory; '
            "print(get_package_prefix('stereo_normal_ros')); "
            "print(get_package_share_directory('stereo_normal_ros'))")
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix))
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, check=True)
    assert result.stdout.split() == [str(prefix), str(share)]
    # The Python package itself is installed beside it, with what the launch files
    # import from it.
    [site] = prefix.glob('lib/python3*/site-packages')
    assert (site / 'stereo_normal_ros' / 'core' / 'geometry.py').is_file()
    code = ('from stereo_normal_ros.ros import launch_args; print(launch_args.__file__); '
            'print(*launch_args.LIFECYCLE_ARGUMENTS)')
    result = subprocess.run([sys.executable, '-c', code], env=_installed_environment(prefix),
                            cwd=colcon_install, capture_output=True, text=True, check=True)
    assert result.stdout.splitlines() == [
        str(site / 'stereo_normal_ros' / 'ros' / 'launch_args.py'), ' '.join(LIFECYCLE_ARGUMENTS)]


def _spinning(node, context, process, name, timeout_s=HANG_GUARD_S):
    """Return whether node ``name`` publishes /diagnostics (it spins) within the timeout."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    statuses = []
    subscription = node.create_subscription(
        DiagnosticArray, '/diagnostics', lambda msg: statuses.extend(s.name for s in msg.status),
        10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and process.poll() is None and name not in statuses:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        node.destroy_subscription(subscription)
    return name in statuses


def _installed_environment(prefix):
    """Return the environment that ``source install/setup.bash`` gives this package."""
    [site] = prefix.glob('lib/python3*/site-packages')
    return dict(os.environ, AMENT_PREFIX_PATH=str(prefix),
                PYTHONPATH=os.pathsep.join([str(site), os.environ.get('PYTHONPATH', '')]))


def _run_installed(colcon_install, executable, check):
    """
    Run an installed executable on the shipped parameter file; return its exit code and output.

    ``check(node, context, process)`` runs with a probe node of its own in
    ``context``; then the executable gets SIGINT.
    """
    import rclpy

    prefix = colcon_install / 'stereo_normal_ros'
    params = prefix / 'share' / 'stereo_normal_ros' / 'config' / 'stereo_normal.yaml'
    process = subprocess.Popen(
        [str(prefix / 'lib' / 'stereo_normal_ros' / executable), '--ros-args', '--params-file',
         str(params)], env=_installed_environment(prefix), cwd=colcon_install,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    output = OutputLines(process)
    try:
        output.wait_for_line(NODE_ACTIVE_LINE)
    except AssertionError:
        process.kill()
        raise
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f'{executable}_probe', context=context)
    try:
        check(node, context, process)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        process.send_signal(signal.SIGINT)
        output = output.finish()
    return process.returncode, output


def test_the_colcon_installed_executable_runs_the_node(colcon_install):
    service = '/stereo_normal_triangulation/correct_principal_points'

    def check(node, context, process):
        # Ready once it spins (its kernels compile in the background meanwhile):
        # a signal while it is still being built would end it without its lines.
        assert _spinning(node, context, process, 'stereo_normal_triangulation')

        def served():
            from rclpy.impl.implementation_singleton import rclpy_implementation
            try:
                return service in dict(node.get_service_names_and_types_by_node(
                    'stereo_normal_triangulation', '/'))
            except rclpy_implementation.NodeNameNonExistentError:
                return False    # its /diagnostics came before the graph knew the node
        wait_until(served, f'the service {service}', process=process)
    returncode, output = _run_installed(colcon_install, 'triangulation_node', check)
    assert returncode == 0, output
    # A clean shutdown on SIGINT, with the counters logged.
    assert 'shutting down; counts' in output


def test_the_colcon_installed_matcher_runs_on_the_shipped_parameters(colcon_install):
    def check(node, context, process):
        assert _spinning(node, context, process, 'stereo_keypoint_matcher')
        topics = dict(node.get_topic_names_and_types())
        assert topics.get('/left/image_rect') == ['sensor_msgs/msg/Image']
        assert topics.get('/keypoint_tracks') == ['sensor_msgs/msg/PointCloud2']
    returncode, output = _run_installed(colcon_install, 'stereo_matcher_node', check)
    assert returncode == 0, output
    assert 'matching left/right (row_search, 2000 features)' in output
    assert 'shutting down; counts' in output


#: The arguments both launch files take first, as a rover stack's launch does.
LIFECYCLE_ARGUMENTS = ['params_file', 'namespace', 'use_sim_time', 'autostart', 'log_level']
#: What declares them, and the profile, for both launch files (from the installed package).
LAUNCH_ARGS = PACKAGE_ROOT / 'stereo_normal_ros' / 'ros' / 'launch_args.py'


def _function_of(tree, name):
    """Return the top-level function ``name`` of a parsed module."""
    [function] = [node for node in tree.body
                  if isinstance(node, ast.FunctionDef) and node.name == name]
    return function


def _function(path, name):
    """Return the top-level function ``name`` of a Python file, parsed."""
    return _function_of(ast.parse(path.read_text()), name)


def _called(call):
    """Return the name a call calls: ``Node``, ``launch_args.node_options``."""
    return ast.unparse(call.func)


def _calls(tree):
    """Return the calls of a parsed tree in the order of the source (ast.walk is breadth first)."""
    return sorted((node for node in ast.walk(tree) if isinstance(node, ast.Call)),
                  key=lambda call: (call.lineno, call.col_offset))


def _argument_defaults(tree):
    """Return {argument: default} of the literal-named arguments a parsed tree declares."""
    defaults = {}
    for call in _calls(tree):
        if _called(call) == 'DeclareLaunchArgument' and isinstance(call.args[0], ast.Constant):
            keywords = {k.arg: k.value for k in call.keywords}
            defaults[call.args[0].value] = ast.unparse(keywords['default_value'])
    return defaults


def _shared_file(default):
    """Return the package file that a default ``_shared('config', name)`` names."""
    call = ast.parse(default, mode='eval').body
    assert isinstance(call, ast.Call) and _called(call) == '_shared', default
    return PACKAGE_ROOT.joinpath(*(ast.literal_eval(a) for a in call.args))


def test_the_lifecycle_arguments_are_declared_once_with_their_defaults():
    from stereo_normal_ros.ros import launch_args
    assert list(launch_args.LIFECYCLE_ARGUMENTS) == LIFECYCLE_ARGUMENTS
    defaults = _argument_defaults(_function(LAUNCH_ARGS, 'lifecycle_arguments'))
    assert list(defaults) == LIFECYCLE_ARGUMENTS
    assert _shared_file(defaults.pop('params_file')) == \
        PACKAGE_ROOT / 'config' / 'stereo_normal.yaml'
    assert defaults == {'namespace': "''", 'use_sim_time': "'false'", 'autostart': "'true'",
                        'log_level': "'info'"}
    # The files are looked up where colcon installs them: the package's share directory.
    shared = ast.unparse(_function(LAUNCH_ARGS, '_shared'))
    assert "get_package_share_directory('stereo_normal_ros'), *parts" in shared
    # launch and launch_ros only when a function is called (under ros2 launch).
    top_level = {node.names[0].name if isinstance(node, ast.Import) else node.module
                 for node in ast.parse(LAUNCH_ARGS.read_text()).body
                 if isinstance(node, (ast.Import, ast.ImportFrom))}
    assert not {m for m in top_level if m.split('.')[0] in ('launch', 'launch_ros')}


def _check_node_options():
    """Check what the lifecycle arguments set in each node: the file, the clock, the start."""
    function = _function(LAUNCH_ARGS, 'node_options')
    [returned] = [n.value for n in ast.walk(function) if isinstance(n, ast.Return)]
    options = {ast.literal_eval(k): ast.unparse(v) for k, v in zip(returned.keys, returned.values)}
    assert options == {
        'namespace': "LaunchConfiguration('namespace')",
        # The parameter file, then the lifecycle's and the clock's, then the caller's.
        'parameters': "[LaunchConfiguration('params_file'), lifecycle, *parameters]",
        'ros_arguments': "['--log-level', LaunchConfiguration('log_level')]",
        'output': "'screen'",
        # A node that a Ctrl-C missed gets SIGTERM after 1 s, not launch's 5 s; still
        # launch's own sigterm_timeout:=S on the command line.
        'sigterm_timeout':
            "LaunchConfiguration('sigterm_timeout', default=str(SIGTERM_TIMEOUT_S))",
        # The launch's pid (the launch file runs in it): a node it leaves behind ends.
        'additional_env': '{LAUNCH_PID_VARIABLE: str(os.getpid())}'}
    from stereo_normal_ros.ros import launch_args
    assert launch_args.SIGTERM_TIMEOUT_S == 1.0
    [lifecycle] = [n.value for n in ast.walk(function) if isinstance(n, ast.Assign)
                   and ast.unparse(n.targets[0]) == 'lifecycle']
    assert [ast.literal_eval(k) for k in lifecycle.keys] == ['use_sim_time', 'autostart']
    for key, value in zip(lifecycle.keys, lifecycle.values):
        # Typed as the nodes declare them.
        expected = 'ParameterValue(LaunchConfiguration(%s), value_type=bool)' % ast.unparse(key)
        assert ast.unparse(value) == expected


def test_launch_file_has_the_canonical_jazzy_form():
    tree, nodes, declared = _launch_nodes(LAUNCH_FILE)
    assert len(nodes) == 1
    node = nodes[0]
    assert ast.literal_eval(node['package']) == 'stereo_normal_ros'
    assert ast.literal_eval(node['executable']) == 'triangulation_node'
    assert ast.literal_eval(node['name']) == 'stereo_normal_triangulation'
    # Namespace, parameters (file, use_sim_time, autostart), log level: the lifecycle
    # arguments', and nothing more.
    assert ast.unparse(node[None]) == 'launch_args.node_options()'
    _check_node_options()
    assert declared == ['launch_args.lifecycle_arguments', 'launch_args.with_fastdds_profile']
    _check_fastdds_profile(tree)
    # The executable it names is the one setup.py installs.
    setup = (PACKAGE_ROOT / 'setup.py').read_text()
    assert "'triangulation_node = stereo_normal_ros.ros.executables:triangulation_node'" \
        in setup


def test_default_config_is_a_parameter_file_for_the_node():
    config = yaml.safe_load((PACKAGE_ROOT / 'config' / 'stereo_normal.yaml').read_text())
    # The rig once, for every node (/**), then each node's own keys.
    assert list(config) == ['/**', 'stereo_normal_triangulation', 'stereo_keypoint_matcher']
    params = config['/**']['ros__parameters']
    for name in params['camera_names']:
        assert len(params['cameras'][name]['position']) == 3
    assert params['triangulation_pair'][0] in params['camera_names']
    assert params['triangulation_pair'][1] in params['camera_names']
    for node in ('stereo_normal_triangulation', 'stereo_keypoint_matcher'):
        own = config[node]['ros__parameters']
        assert not set(own) & set(params), node


def _check_fastdds_profile(tree):
    """Check the profile: the shipped one by default, to the launched processes; 'none': off."""
    function = _function(LAUNCH_ARGS, 'with_fastdds_profile')
    calls = _calls(function)
    assert _shared_file(_argument_defaults(function)['fastdds_profile']) == \
        PACKAGE_ROOT / 'config' / 'fastdds_large_images.xml'
    assert (PACKAGE_ROOT / 'config' / 'fastdds_large_images.xml').is_file()
    [condition] = [ast.unparse(n.value) for n in ast.walk(function) if isinstance(n, ast.Assign)
                   and ast.unparse(n.targets[0]) == 'with_profile']
    assert condition == ("IfCondition(AndSubstitution(NotEqualsSubstitution(fastdds_profile, ''), "
                         "NotEqualsSubstitution(fastdds_profile, 'none')))")
    [environment] = [c for c in calls if _called(c) == 'SetEnvironmentVariable']
    assert [ast.unparse(a) for a in environment.args] == [
        "'FASTRTPS_DEFAULT_PROFILES_FILE'", 'fastdds_profile']
    assert ast.unparse({k.arg: k.value for k in environment.keywords}['condition']) == \
        'with_profile'
    # In a scoped group with the actions given: it reaches their processes only.
    [group] = [c for c in calls if _called(c) == 'GroupAction']
    keywords = {k.arg: k.value for k in group.keywords}
    assert ast.literal_eval(keywords['scoped']) is True
    assert [ast.unparse(a) for a in keywords['actions'].elts] == [
        ast.unparse(environment), '*actions']
    # The launch file's nodes are those actions, each of them.
    [returned] = [n.value for n in ast.walk(_function_of(tree, 'generate_launch_description'))
                  if isinstance(n, ast.Return)]
    assert _called(returned) == 'LaunchDescription'
    [everything] = returned.args
    assert isinstance(everything, ast.BinOp) and isinstance(everything.op, ast.Add)
    profiled = everything.right
    assert _called(profiled) == 'launch_args.with_fastdds_profile'
    [actions] = profiled.args
    assert actions.elts and {_called(a) for a in actions.elts} == {'Node'}
    assert len(actions.elts) == len([c for c in _calls(tree) if _called(c) == 'Node'])


def _launch_nodes(path):
    """Return a launch file's tree, its nodes' keywords (** ones under None), what it declares."""
    tree = ast.parse(path.read_text())
    imports = {(node.module, alias.name) for node in ast.walk(tree)
               if isinstance(node, ast.ImportFrom) for alias in node.names}
    assert ('launch', 'LaunchDescription') in imports
    assert ('launch_ros.actions', 'Node') in imports
    # The shared arguments from the installed package, beside the nodes' modules.
    assert ('stereo_normal_ros.ros', 'launch_args') in imports
    _function_of(tree, 'generate_launch_description')
    calls = _calls(tree)
    nodes = [{k.arg: k.value for k in c.keywords} for c in calls if _called(c) == 'Node']
    declared = [ast.unparse(c.args[0]) if _called(c) == 'DeclareLaunchArgument' else _called(c)
                for c in calls if _called(c) in (
                    'DeclareLaunchArgument', 'launch_args.lifecycle_arguments',
                    'launch_args.with_fastdds_profile')]
    return tree, nodes, declared


def test_pipeline_launch_file_starts_both_nodes_from_one_parameter_file():
    tree, nodes, declared = _launch_nodes(PIPELINE_LAUNCH_FILE)
    assert [(ast.literal_eval(n['executable']), ast.literal_eval(n['name']) if 'name' in n
             else None) for n in nodes] == [
        ('stereo_matcher_node', 'stereo_keypoint_matcher'),
        ('triangulation_node', 'stereo_normal_triangulation'),
        # One process, both nodes: a name would rename both.
        ('stereo_pipeline_node', None)]
    # Each: the lifecycle arguments' namespace, parameters (one file, use_sim_time,
    # autostart) and log level; the matcher's the streams' parameters too.
    matcher_options, triangulation_options, pipeline_options = (
        ast.unparse(n[None]) for n in nodes)
    assert matcher_options == pipeline_options == 'launch_args.node_options(streams)'
    assert triangulation_options == 'launch_args.node_options()'
    _check_node_options()
    # Arguments: the lifecycle's, the matcher's streams, image (rectified, raw) and
    # camera-info topics per camera, one process or two, the Fast DDS profile.
    assert declared == ['launch_args.lifecycle_arguments'] + [
        "'image_transport'", "'rectify'", "'sync_tolerance_s'", "f'{camera}_image'",
        "f'{camera}_image_raw'", "f'{camera}_camera_info'", "'single_process'",
        'launch_args.with_fastdds_profile']
    [streams] = [ast.unparse(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
                 and ast.unparse(n.targets[0]) == 'streams']
    for name in ('image_transport', 'rectify', 'sync_tolerance_s'):
        assert f"'{name}': " in streams and f"LaunchConfiguration('{name}')" in streams
    calls = _calls(tree)
    [single] = [{k.arg: k.value for k in c.keywords} for c in calls
                if _called(c) == 'DeclareLaunchArgument'
                and ast.unparse(c.args[0]) == "'single_process'"]
    assert ast.literal_eval(single['default_value']) == 'false'
    assert [ast.unparse(n['condition']) for n in nodes] == [
        'UnlessCondition(single_process)', 'UnlessCondition(single_process)',
        'IfCondition(single_process)']
    _check_fastdds_profile(tree)
    cameras = [ast.literal_eval(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
               and ast.unparse(n.targets[0]) == 'cameras']
    assert cameras == [('left', 'right', 'top')]
    # Both nodes take the camera-info remappings; the matcher the image ones too.
    matcher, triangulation, pipeline = (ast.unparse(n['remappings']) for n in nodes)
    assert matcher == pipeline == 'image_remappings + info_remappings'
    assert triangulation == 'info_remappings'
    [images] = [ast.unparse(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
                and ast.unparse(n.targets[0]) == 'image_remappings']
    assert "(f'{camera}/image_rect', LaunchConfiguration(f'{camera}_image'))" in images
    assert "(f'{camera}/image_raw', LaunchConfiguration(f'{camera}_image_raw'))" in images
    [info] = [ast.unparse(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
              and ast.unparse(n.targets[0]) == 'info_remappings']
    assert "(f'{camera}/camera_info', LaunchConfiguration(f'{camera}_camera_info'))" in info
    setup = (PACKAGE_ROOT / 'setup.py').read_text()
    assert "'stereo_matcher_node = stereo_normal_ros.ros.executables:stereo_matcher_node'" \
        in setup
    assert "'stereo_pipeline_node = stereo_normal_ros.ros.executables:stereo_pipeline_node'" \
        in setup
