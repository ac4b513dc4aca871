from guide.cli.main import main


def test_unknown_verb_lists_valid(capsys):
    assert main(["nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown verb 'nope'" in err and "train" in err


def test_help_lists_verbs(capsys):
    assert main(["--help"]) == 0
    assert "terrain" in capsys.readouterr().out
