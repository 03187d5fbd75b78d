"""Co-active rewards learning (paper Section IV-C, Algorithm 1) and the weight store.

* :mod:`~coadapt_ros.learning.feedback`: a correction brought onto the robot's samples
  (resampled by time, ends eased onto the robot's, aligned by tool progress) and the learning
  error ``e``;
* :mod:`~coadapt_ros.learning.learner`: the update rules (the paper's and the checked one) and
  :class:`CoactiveLearner`;
* :mod:`~coadapt_ros.learning.store`: :class:`WeightStore`, the weights per object with their
  history, and the published weight tables.
"""

from coadapt_ros.learning.feedback import (align_feedback, check_endpoints, ease_ends,
                                           learning_error, prepare_feedback, tool_progress)
from coadapt_ros.learning.learner import (CoactiveLearner, coactive_step, component_names,
                                          LEARNING_RULES, learning_rate, path_manners,
                                          POSTURE_UNITS, posture_step, scaled_step,
                                          UpdateReport)
from coadapt_ros.learning.store import (check_weights_path, STORE_FORMAT, STORE_VERSION,
                                        weights_from_table, WeightStore)
from coadapt_ros.scene import check_context_name

__all__ = ['align_feedback', 'check_context_name', 'check_endpoints', 'check_weights_path',
           'CoactiveLearner', 'coactive_step', 'component_names', 'ease_ends',
           'LEARNING_RULES', 'learning_error', 'learning_rate', 'path_manners',
           'POSTURE_UNITS', 'posture_step', 'prepare_feedback', 'scaled_step', 'STORE_FORMAT',
           'STORE_VERSION', 'tool_progress', 'UpdateReport',
           'weights_from_table', 'WeightStore']
