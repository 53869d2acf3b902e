# header.frame_id = parent, child_frame_id = child: p_in_parent = transform * p_in_child.
Header header
string child_frame_id
Transform transform
