"""The hand-object contact distance shared by every layer that asks "does the hand touch?".

A hand vertex is in contact when it is within :data:`CONTACT_THRESHOLD` (4.5 mm, LatentHOI's
``has_contact`` radius and HO-Flow's contact-ratio radius) of the object. One definition here,
the lowest layer that needs it (it is a distance between surfaces): the data preprocessing
labels (``hoflow.data.preprocess.label_contact``), the 'exact' metric protocol
(``hoflow.metrics.protocols``), the viewer's red highlighting (``hoflow.viz.scene``) and the
synthetic data's quality gates (``hoflow.synth``) all import it.
"""

CONTACT_THRESHOLD = 0.0045  # metres
