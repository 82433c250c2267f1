

def test_an_unreachable_ray_address_gives_up_in_one_line_within_its_timeout(tmp_path):
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    done = cli_run(GOOD, tmp_path / "run", "--executor", "ray", "--workers", "2",
                   "--ray-address", f"127.0.0.1:{port}", "--ray-timeout", "1")  # fmt: skip
    assert done.returncode == 2 and not (tmp_path / "run").exists()
    assert done.stderr == (
        f"error: cannot reach the Ray cluster at 127.0.0.1:{port} within 1 s (Connection refused): is it running "
        "there? (wait longer with --ray-timeout)\n"
    )
