# Translation (metres) and rotation of a child frame in its parent.
Vector3 translation
Quaternion rotation
