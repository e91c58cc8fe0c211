"""The two training scripts repeat the paper's shared pieces on purpose (CleanRL style: each file
stands alone).  This test keeps the twins identical, so a fix to one cannot silently miss the
other."""

import ast
import os

from helpers import ROOT

TWINS = ["TrajectoryPool", "goal_distances", "initial_state_distances", "pool_values", "value_bias_scale", "curriculum_cost",
         "match_curriculum", "BidirectionalCurriculum", "target_pairs", "TaskGoals", "draw_goal",
         "goals_image", "next_mode", "Diverged", "check_finite", "mlp", "EnsembleLinear", "available_memory_bytes",
         "check_memory", "parse_step_counts", "checkpoint_step", "list_checkpoints", "latest_checkpoint",
         "write_checkpoint", "load_checkpoint", "to_plain", "from_plain", "open_csv", "check_resume", "RunLog",
         "StopSignals", "save_model", "make_checkpoint", "restore_checkpoint",
         "variant_name", "default_run_name", "format_duration", "main"]


def definitions(script):
    src = open(os.path.join(ROOT, script)).read()
    tree = ast.parse(src)
    out = {n.name: ast.get_source_segment(src, n) for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    out.update({t.id: ast.get_source_segment(src, n) for n in tree.body if isinstance(n, ast.Assign)
                for t in n.targets if isinstance(t, ast.Name)})
    return out


def test_shared_definitions_are_identical_in_both_scripts():
    sac, c = definitions("ibc_sac_continuous.py"), definitions("ibc_c_learning.py")
    for name in TWINS + ["RESUMABLE_CHANGES", "CHECKPOINT_FORMAT"]:
        assert name in sac and name in c, name
        assert sac[name] == c[name], f"{name} differs between ibc_sac_continuous.py and ibc_c_learning.py"
