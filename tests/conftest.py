import os
import sys

# Tests import the project from the checkout (envs/ and rlfd/ live at the top level).
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
